import numpy as np
import pytest
import torch

from dtbench.models import ModelConfig, build_model
from dtbench.models.blocks import fast_dropout, sinusoidal_table

B, K, OBS, ACT = 2, 6, 11, 3


def make(model: str, **kw) -> torch.nn.Module:
    torch.manual_seed(0)
    cfg = ModelConfig(
        model=model,
        obs_dim=OBS,
        act_dim=ACT,
        context=K,
        n_layer=2,
        n_head=2,
        d_model=32,
        dropout=0.0,
        **kw,
    )
    net = build_model(cfg).eval()
    if model == "ddt":  # move the adaLN map off its identity init so R̂ matters
        with torch.no_grad():
            net.norm.to_scale_shift.weight.normal_(0, 0.5)
    return net


def inputs(seed=0):
    g = torch.Generator().manual_seed(seed)
    return (
        torch.randn(B, K, OBS, generator=g),
        torch.rand(B, K, ACT, generator=g) * 2 - 1,
        torch.randn(B, K, 1, generator=g),
        torch.randint(0, 1000, (B, K), generator=g),
    )


def run(net, s, a, r, t):
    with torch.no_grad():
        return net(s, a, r, t)


ALL = ["dt", "ddt", "bc"]
VARIANTS = [{}, {"residual": "gated"}, {"timestep_embedding": "sinusoidal"}]


@pytest.mark.parametrize("model", ALL)
@pytest.mark.parametrize("variant", VARIANTS, ids=["plain", "gated", "sinusoidal"])
def test_causality_later_tokens_never_change_earlier_predictions(model, variant):
    net = make(model, **variant)
    s, a, r, t = inputs()
    base = run(net, s, a, r, t)
    assert base.shape == (B, K, ACT)
    for j in range(K):
        for which in range(4):
            x = [v.clone() for v in (s, a, r, t)]
            if which == 3:
                x[3][:, j] = (x[3][:, j] + 17) % 1000
            else:
                x[which][:, j] += 1.0
            out = run(net, *x)
            # steps before j never change; the action at step j is not seen by step j either
            first_fixed = j + 1 if which == 1 else j
            torch.testing.assert_close(out[:, :first_fixed], base[:, :first_fixed])


@pytest.mark.parametrize("model", ALL)
def test_padding_changes_no_valid_prediction(model):
    net = make(model)
    s, a, r, t = inputs()
    valid = 3  # right padding: steps 3.. are padding
    base = run(net, s, a, r, t)
    s2, a2, r2, t2 = (v.clone() for v in (s, a, r, t))
    s2[:, valid:] = 9.0
    a2[:, valid:] = -1.0
    r2[:, valid:] = 5.0
    t2[:, valid:] = 999
    torch.testing.assert_close(run(net, s2, a2, r2, t2)[:, :valid], base[:, :valid])


def test_ddt_has_2k_tokens_and_depends_only_on_current_rtg():
    net = make("ddt")
    seen = {}
    net.backbone.register_forward_hook(lambda m, i, o: seen.update(len=i[0].shape[1]))
    s, a, r, t = inputs()
    base = run(net, s, a, r, t)
    assert seen["len"] == 2 * K
    for i in range(K):
        r2 = r.clone()
        r2[:, i] += 1.0
        out = run(net, s, a, r2, t)
        changed = (out - base).abs().amax(dim=(0, 2)) > 1e-6
        assert changed.tolist() == [j == i for j in range(K)]


def test_dt_has_3k_tokens_and_depends_on_rtg_history():
    net = make("dt")
    seen = {}
    net.backbone.register_forward_hook(lambda m, i, o: seen.update(len=i[0].shape[1]))
    s, a, r, t = inputs()
    base = run(net, s, a, r, t)
    assert seen["len"] == 3 * K
    r2 = r.clone()
    r2[:, 0] += 1.0
    out = run(net, s, a, r2, t)
    assert ((out - base).abs().amax(dim=(0, 2)) > 1e-6).all()  # R̂_0 reaches every later step


def test_bc_ignores_every_rtg():
    net = make("bc")
    s, a, r, t = inputs()
    torch.testing.assert_close(run(net, s, a, r * 0 + 100.0, t), run(net, s, a, r, t))
    assert not any("to_scale_shift" in n for n, _ in net.named_parameters())


def test_ddt_adaln_starts_at_identity():
    torch.manual_seed(0)
    net = build_model(ModelConfig(model="ddt", context=K, d_model=32, dropout=0.0)).eval()
    s, a, r, t = inputs()
    torch.testing.assert_close(run(net, s, a, r * 0 + 3.0, t), run(net, s, a, r, t))
    w = net.norm.to_scale_shift
    assert torch.all(w.weight == 0) and torch.all(w.bias[:32] == 1) and torch.all(w.bias[32:] == 0)


def test_k1_and_timesteps_beyond_the_table():
    torch.manual_seed(0)
    for model in ALL:
        net = build_model(ModelConfig(model=model, context=1, d_model=32, dropout=0.0)).eval()
        out = net(
            torch.randn(1, 1, 11).expand(4, 1, 11),
            torch.zeros(4, 1, 3),
            torch.ones(4, 1, 1),
            torch.tensor([[0], [999], [1000], [5000]]),
        )
        assert out.shape == (4, 1, 3) and torch.isfinite(out).all()
        torch.testing.assert_close(out[2], out[3])  # clamped to the last row


def test_sinusoidal_embedding_starts_sinusoidal_and_trains():
    net = build_model(ModelConfig(model="dt", timestep_embedding="sinusoidal", d_model=32))
    table = net.timestep.table.weight
    torch.testing.assert_close(table.detach(), sinusoidal_table(1000, 32))
    assert table.requires_grad


def test_gated_residual_adds_gate_parameters():
    plain = build_model(ModelConfig(model="dt"))
    gated = build_model(ModelConfig(model="dt", residual="gated"))
    n = sum(p.numel() for p in gated.parameters()) - sum(p.numel() for p in plain.parameters())
    assert n == 3 * 2 * 6 * 128 * 128  # layers × gates × six d×d matrices


def test_fast_dropout_rate_and_scale():
    torch.manual_seed(0)
    x = torch.ones(200_000)
    y = fast_dropout(x, 0.1, training=True)
    assert abs((y == 0).float().mean().item() - 0.1) < 0.005
    assert abs(y.mean().item() - 1.0) < 0.01
    assert torch.equal(fast_dropout(x, 0.1, training=False), x)


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="unknown model"):
        ModelConfig(model="gpt")
    with pytest.raises(ValueError, match="multiple of heads"):
        ModelConfig(d_model=30, n_head=4)
    with pytest.raises(ValueError, match="context"):
        ModelConfig(context=0)


@pytest.mark.parametrize("model", ALL)
@pytest.mark.parametrize("variant", VARIANTS, ids=["plain", "gated", "sinusoidal"])
def test_predict_last_equals_the_full_forward(model, variant):
    net = make(model, **variant)
    for n in (1, 4, K):
        s, a, r, t = (v[:, :n] for v in inputs(n))
        with torch.no_grad():
            torch.testing.assert_close(net.predict_last(s, a, r, t), net(s, a, r, t)[:, -1])


def test_activation_and_init_options():
    """relu/reference are the DT paper's gym code: ReLU in the MLP, GPT-2's init inside the
    transformer only (embeddings and head keep PyTorch's defaults); the paper preset uses
    both, the cpu preset keeps gelu/gpt2."""
    from dtbench.train.config import resolve_config

    paper = resolve_config("paper", "dt", 11, 3, {}).model
    cpu = resolve_config("cpu", "dt", 11, 3, {}).model
    assert (paper.activation, paper.init) == ("relu", "reference")
    assert (cpu.activation, cpu.init) == ("gelu", "gpt2")
    torch.manual_seed(0)
    ref = build_model(ModelConfig(model="dt", activation="relu", init="reference"))
    torch.manual_seed(0)
    gpt = build_model(ModelConfig(model="dt"))
    assert isinstance(ref.backbone.blocks[0].mlp.act, torch.nn.ReLU)
    assert isinstance(gpt.backbone.blocks[0].mlp.act, torch.nn.GELU)
    # nn.Embedding's default is N(0, 1); GPT-2's N(0, 0.02)
    assert float(ref.timestep.table.weight.detach().std()) == pytest.approx(1.0, abs=0.05)
    assert float(gpt.timestep.table.weight.detach().std()) == pytest.approx(0.02, abs=0.002)
    # inside the transformer both use GPT-2's init
    for m in (ref, gpt):
        assert float(m.backbone.blocks[0].mlp.fc.weight.detach().std()) == pytest.approx(
            0.02, abs=0.002
        )
    # nn.Linear's default bound 1/sqrt(in) for the state embedding, not N(0, 0.02)
    assert float(ref.embed_state.weight.detach().abs().max()) <= 1 / np.sqrt(11) + 1e-6
    assert ref.embed_state.weight.detach().std() > 0.1


def test_ddt_rtg_clip_holds_the_return_inside_the_data():
    cfg = ModelConfig(
        model="ddt",
        obs_dim=11,
        act_dim=3,
        context=4,
        n_layer=1,
        d_model=32,
        rtg_clip="data",
        head_layers=1,
    )
    m = build_model(cfg).eval()
    m.rtg_bounds.copy_(torch.tensor([0.0, 3.0]))
    s, a = torch.randn(2, 4, 11), torch.randn(2, 4, 3)
    t = torch.arange(4).repeat(2, 1)
    at_max = m.predict_last(s, a, torch.full((2, 4, 1), 3.0), t)
    beyond = m.predict_last(s, a, torch.full((2, 4, 1), 50.0), t)
    torch.testing.assert_close(at_max, beyond)
    assert len([x for x in m.predict_action if isinstance(x, torch.nn.Linear)]) == 1
    with pytest.raises(ValueError, match="ddt only"):
        ModelConfig(model="dt", rtg_clip="data")


def test_rvs_conditions_on_the_average_return_to_go_and_has_no_history():
    from dtbench.data.sampler import Batch

    cfg = ModelConfig(model="rvs", obs_dim=11, act_dim=3, context=4, mlp_width=32)
    m = build_model(cfg).eval()
    rtg = torch.full((1, 4, 1), 0.5)
    t = torch.tensor([[0, 500, 900, 999]])
    c = m._condition(rtg, t)[0, :, 0]
    torch.testing.assert_close(c, 0.5 * 1000 / torch.tensor([1000.0, 500.0, 100.0, 1.0]))
    total = build_model(ModelConfig(model="rvs", rtg_conditioning="total", mlp_width=32))
    torch.testing.assert_close(total._condition(rtg, t), rtg)
    s, a = torch.randn(2, 4, 11), torch.randn(2, 4, 3)
    r, ts = torch.rand(2, 4, 1), torch.arange(4).repeat(2, 1)
    full = m(s, a, r, ts)
    s2 = s.clone()
    s2[:, :3] = 9.0  # no history: earlier steps change nothing at the last
    torch.testing.assert_close(m.predict_last(s2, a, r, ts), full[:, -1])
    # the Gaussian NLL of actions at the mean with std 1: 0.5·log(2π) per dim
    mask = torch.ones(2, 4, dtype=torch.bool)
    loss = m.loss(Batch(s, m._mean(s, r, ts).detach(), r, ts, mask))
    assert float(loss.detach()) == pytest.approx(3 * 0.5 * np.log(2 * np.pi), rel=1e-5)


def test_edt_candidates_mask_and_elastic_choice(monkeypatch):
    from dtbench.models.edt import candidate_lengths

    assert candidate_lengths(20) == [20, 10, 5, 3, 2]
    assert candidate_lengths(1) == [1] and candidate_lengths(2) == [2]
    cfg = ModelConfig(
        model="edt", obs_dim=11, act_dim=3, context=6, n_layer=2, d_model=32, dropout=0.0
    )
    torch.manual_seed(0)
    m = build_model(cfg).eval()
    s, a = torch.randn(2, 6, 11), torch.randn(2, 6, 3)
    r, t = torch.rand(2, 6, 1), torch.arange(6).repeat(2, 1)
    with torch.no_grad():
        v, act = m.values(s, a, r, t), m(s, a, r, t)
        r2 = r.clone()
        r2[:, 1:] += 3.0  # later return tokens: hidden from every state token
        torch.testing.assert_close(m.values(s, a, r2, t), v)
        assert not torch.allclose(m(s, a, r2, t)[:, 1:], act[:, 1:])  # R̂_t reaches a_t
        torch.testing.assert_close(m.predict_last(s, a, r, t), act[:, -1])
    calls = []

    def fake_last(states, actions, rtg, timesteps):  # the value prefers 3 steps of history
        n = states.shape[1]
        calls.append(n)
        value = torch.tensor([-abs(n - 3.0), -abs(n - 6.0)])
        return torch.full((2, 3), float(n)), value

    monkeypatch.setattr(m, "_last", fake_last)
    out, lengths = m.elastic_last(s, a, r, t)
    assert calls == [6, 3, 2] and lengths.tolist() == [3, 6]
    assert out[:, 0].tolist() == [3.0, 6.0]
