"""dtbench's SAC learner: several independent SAC learners trained in lockstep, one kernel set.

SAC as Stable-Baselines3 implements it with the RL-zoo MuJoCo settings (the `SACRecipe`):
tanh-Gaussian actor and twin critics, 2×256 ReLU, automatic entropy tuning towards -act_dim,
lr 3e-4, batch 256, τ 0.005, γ 0.99, one gradient step per env step after 10,000 uniform
random steps, rollout actions sampled from the policy.

What differs is how it runs. A group of L learners (say hopper, halfcheetah and walker2d)
keeps its weights stacked ([L, in, out], the twin critics as 2L), so one batched matmul does
the work of 2L small ones and the per-op overhead is paid once per group. Each learner's loss
is a mean over its own batch and the losses are summed, so the gradients, Adam's per-element
updates and the entropy coefficients stay those of L separate runs. Envs with fewer
observation or action dims are zero-padded, with their padded action dims masked out of the
critic input, the log-probability and the entropy target. The hidden layers run under bf16
autocast on CPUs with AMX (about 7× the fp32 matmul rate there) or AVX-512 BF16 and on
CUDA; the output layers of actor and critics and all losses stay fp32.

Each learner owns its directory, laid out as sac.py's (evals.csv, snapshots/, state.json),
plus `checkpoint.pt` (its slice of the weights and Adam moments) and `replay.npz` (every
transition it stored, in order). A group resumes from its learners' checkpoints.
"""

from __future__ import annotations

import math
import zlib
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from dtbench.behavior.policy import LOG_STD_MAX, LOG_STD_MIN, TanhGaussianActor
from dtbench.behavior.recipe import SACRecipe
from dtbench.envs import EnvInfo
from dtbench.fsutil import save_npz

LEARNER_NAME = "dtbench SAC (batched lockstep learners, bf16 hidden layers where fast)"


def fast_bf16_available(device: str = "cpu") -> bool:
    """bf16 matmuls pay off on CUDA and on CPUs with AMX or AVX-512 BF16 (the trainer's rule)."""
    from dtbench.device import use_bf16

    return use_bf16("auto", torch.device(device))


class StackedMLP(nn.Module):
    """n independent MLPs in_dim → hidden… → out_dim with weights stacked along dim 0.

    Member k reads the input positions in_rows[k] and writes the output positions out_cols[k];
    the rest is zero padding, whose weights start (and, fed zeros and masked, stay) at zero.
    Its weights are drawn as nn.Linear draws them for its real sizes, from a generator seeded
    with seeds[k], so a member does not depend on the group it is trained in.
    """

    def __init__(
        self, in_rows: list, d_in: int, hidden: tuple[int, ...], out_cols: list, out_dim: int, seeds
    ):
        super().__init__()
        n = len(in_rows)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        dims = [d_in, *hidden, out_dim]
        gens = [torch.Generator().manual_seed(int(sd)) for sd in seeds]
        for i, (a, b) in enumerate(zip(dims[:-1], dims[1:], strict=True)):
            w = torch.zeros(n, a, b)
            bias = torch.zeros(n, 1, b)
            for k in range(n):
                rows = torch.as_tensor(in_rows[k]) if i == 0 else torch.arange(a)
                cols = torch.as_tensor(out_cols[k]) if i == len(dims) - 2 else torch.arange(b)
                wk = torch.empty(len(cols), len(rows))  # nn.Linear's layout and init
                nn.init.kaiming_uniform_(wk, a=math.sqrt(5), generator=gens[k])
                bound = 1.0 / math.sqrt(len(rows))
                w[k, rows[:, None], cols[None, :]] = wk.T
                bias[k, 0, cols] = torch.empty(len(cols)).uniform_(-bound, bound, generator=gens[k])
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(bias))
        # plain lists of the same Parameters: slicing a ParameterList builds a new module
        # (~70 µs a slice, 4 ms an update)
        self._layers = list(zip(self.weights, self.biases, strict=True))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [n, B, in] → [n, B, out]: hidden layers under the caller's autocast (weight casts
        are cached for one autocast region), the output layer always in fp32."""
        for w, b in self._layers[:-1]:
            x = F.relu(torch.baddbmm(b, x, w))
        w, b = self._layers[-1]
        with torch.autocast(x.device.type, enabled=False):
            return torch.baddbmm(b, x.float(), w)


class LearnerGroup:
    """The networks, optimizers and replay buffers of L lockstep SAC learners."""

    def __init__(
        self,
        envs: list[EnvInfo],
        recipe: SACRecipe,
        bf16: bool,
        device: str = "cpu",
        capacity: int | None = None,
    ):
        self.envs, self.recipe, self.bf16, self.device = envs, recipe, bf16, device
        L = self.L = len(envs)
        self.obs_dims = [e.obs_dim for e in envs]
        self.act_dims = [e.act_dim for e in envs]
        self.do, self.da = max(self.obs_dims), max(self.act_dims)
        hidden = tuple(recipe.net_arch)
        seed = recipe.seed
        actor_seeds = [_seed(seed, e.name, "actor") for e in envs]
        critic_seeds = [_seed(seed, e.name, f"critic{i}") for i in (1, 2) for e in envs]
        do, da = self.do, self.da
        obs_rows = [list(range(o)) for o in self.obs_dims]
        mu_ls_cols = [list(range(a)) + list(range(da, da + a)) for a in self.act_dims]
        self.actor = StackedMLP(obs_rows, do, hidden, mu_ls_cols, 2 * da, actor_seeds).to(device)
        # the critics read [obs padded to do, action padded to da]; critic 1 of each learner
        # first, then critic 2
        q_rows = [
            list(range(o)) + list(range(do, do + a))
            for o, a in zip(self.obs_dims, self.act_dims, strict=True)
        ] * 2
        q_cols = [[0]] * len(q_rows)
        self.critic = StackedMLP(q_rows, do + da, hidden, q_cols, 1, critic_seeds).to(device)
        self.target = StackedMLP(q_rows, do + da, hidden, q_cols, 1, critic_seeds).to(device)
        self.target.load_state_dict(self.critic.state_dict())
        self.target.requires_grad_(False)
        self.log_alpha = torch.zeros(L, 1, device=device, requires_grad=True)
        mask = torch.zeros(L, 1, self.da, device=device)
        for k, a in enumerate(self.act_dims):
            mask[k, 0, :a] = 1.0
        self.act_mask = mask
        self._np_mask = mask[:, 0].cpu().numpy()
        self._np_actor = None
        self.target_entropy = -torch.tensor(self.act_dims, dtype=torch.float32, device=device)
        lr = recipe.learning_rate
        kw = {"lr": lr, "fused": True} if device == "cpu" or device.startswith("cuda") else {}
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), **kw)
        self.opt_critic = torch.optim.Adam(self.critic.parameters(), **kw)
        self.opt_alpha = torch.optim.Adam([self.log_alpha], **kw)
        cap = capacity or recipe.total_steps
        self.size = np.zeros(L, dtype=np.int64)
        self.buf = {
            "observations": np.zeros((L, cap, self.do), np.float32),
            "actions": np.zeros((L, cap, self.da), np.float32),
            "rewards": np.zeros((L, cap), np.float32),
            "terminals": np.zeros((L, cap), bool),
            "timeouts": np.zeros((L, cap), bool),
            "next_observations": np.zeros((L, cap, self.do), np.float32),
        }
        self.reseed(0)

    def reseed(self, step: int) -> None:
        """Each learner's own random streams (batches, policy noise, random actions), seeded
        from its seed, its env and the step reached: a learner draws the same numbers in any
        group, and a group resumed at a step continues as it would from that step."""
        s = self.recipe.seed
        self.rngs = [np.random.default_rng([s, _seed(s, e.name, "batch"), step]) for e in self.envs]
        self.uniform = [
            np.random.default_rng([s, _seed(s, e.name, "uniform"), step]) for e in self.envs
        ]
        self.rollout_rngs = [
            np.random.default_rng([s, _seed(s, e.name, "rollout"), step]) for e in self.envs
        ]
        self.gens = [
            torch.Generator(self.device).manual_seed(_seed(s, e.name, "noise") * 7919 + step)
            for e in self.envs
        ]

    def _noise(self, shape) -> torch.Tensor:
        """Standard normal noise [L, B, da]: learner k's real dims from its own generator."""
        out = torch.zeros(shape, device=self.device)
        for k, (a, g) in enumerate(zip(self.act_dims, self.gens, strict=True)):
            out[k, :, :a] = torch.randn(shape[1], a, generator=g, device=self.device)
        return out

    def random_actions(self) -> np.ndarray:
        """Uniform actions in [-1, 1] (the steps before learning starts), zero on padding."""
        act = np.zeros((self.L, self.da), np.float32)
        for k, (a, u) in enumerate(zip(self.act_dims, self.uniform, strict=True)):
            act[k, :a] = u.uniform(-1.0, 1.0, a)
        return act

    # ----- the policy
    def _pi(self, obs: torch.Tensor, deterministic: bool = False):
        out = self.actor(obs)
        mu, log_std = out[..., : self.da], out[..., self.da :].clamp(LOG_STD_MIN, LOG_STD_MAX)
        if deterministic:
            return torch.tanh(mu) * self.act_mask, None
        eps = self._noise(mu.shape)
        u = mu + log_std.exp() * eps
        # log N(u; mu, std) - log(1 - tanh(u)^2), summed over each learner's real dims
        logp = -0.5 * eps * eps - log_std - 0.5 * math.log(2 * math.pi)
        logp = logp - 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
        return torch.tanh(u) * self.act_mask, (logp * self.act_mask).sum(-1)

    def _q(self, net: StackedMLP, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, act], -1).repeat(2, 1, 1)  # [2L, B, in]
        return net(x).squeeze(-1).view(2, self.L, -1)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """One sampled action per learner for obs [L, do] (padded): [L, da].

        On the CPU the actor runs in numpy on views of its fp32 weights (updated in place by
        the optimizer): for L observations a torch call costs more in dispatch than the
        arithmetic. The noise comes from each learner's own rollout generator.
        """
        if self.device != "cpu":
            with torch.no_grad(), self._autocast():
                a, _ = self._pi(torch.as_tensor(obs, device=self.device).unsqueeze(1))
            return a[:, 0].cpu().numpy()
        if self._np_actor is None:
            self._np_actor = [
                (w.detach().numpy(), b.detach().numpy())
                for w, b in zip(self.actor.weights, self.actor.biases, strict=True)
            ]
        h = np.asarray(obs, np.float32)[:, None, :]
        for w, b in self._np_actor[:-1]:
            h = np.maximum(np.matmul(h, w) + b, 0.0)
        w, b = self._np_actor[-1]
        out = (np.matmul(h, w) + b)[:, 0]
        mu = out[:, : self.da]
        std = np.exp(np.clip(out[:, self.da :], LOG_STD_MIN, LOG_STD_MAX))
        eps = np.zeros_like(mu)
        for k, (a, g) in enumerate(zip(self.act_dims, self.rollout_rngs, strict=True)):
            eps[k, :a] = g.standard_normal(a)
        return (np.tanh(mu + std * eps) * self._np_mask).astype(np.float32)

    def actor_of(self, k: int) -> TanhGaussianActor:
        """Learner k's actor as the TanhGaussianActor that collection rolls out."""
        o, a = self.obs_dims[k], self.act_dims[k]
        ws = [w[k].detach().float().cpu() for w in self.actor.weights]
        bs = [b[k, 0].detach().float().cpu() for b in self.actor.biases]
        actor = TanhGaussianActor(o, a, tuple(self.recipe.net_arch))
        lin = [m for m in actor.latent_pi if isinstance(m, nn.Linear)]
        with torch.no_grad():
            lin[0].weight.copy_(ws[0][:o].T)
            lin[0].bias.copy_(bs[0])
            for m, w, b in zip(lin[1:], ws[1:-1], bs[1:-1], strict=True):
                m.weight.copy_(w.T)
                m.bias.copy_(b)
            actor.mu.weight.copy_(ws[-1][:, :a].T)
            actor.mu.bias.copy_(bs[-1][:a])
            actor.log_std.weight.copy_(ws[-1][:, self.da : self.da + a].T)
            actor.log_std.bias.copy_(bs[-1][self.da : self.da + a])
        return actor.eval()

    # ----- learning
    def add(self, obs, act, rew, term, trunc, next_obs) -> None:
        i = self.size
        ar = np.arange(self.L)
        self.buf["observations"][ar, i] = obs
        self.buf["actions"][ar, i] = act
        self.buf["rewards"][ar, i] = rew
        self.buf["terminals"][ar, i] = term
        self.buf["timeouts"][ar, i] = trunc & ~term
        self.buf["next_observations"][ar, i] = next_obs
        self.size += 1

    def _batch(self):
        """A batch per learner, uniform over its last `buffer_size` transitions (SB3's FIFO
        replay buffer; the arrays keep every transition, which medium-replay is cut from)."""
        b, cap = self.recipe.batch_size, self.recipe.buffer_size
        lows = [max(0, int(n) - cap) for n in self.size]
        idx = np.stack(
            [
                lo + (g.random(b) * (n - lo)).astype(np.int64)
                for g, n, lo in zip(self.rngs, self.size, lows, strict=True)
            ]
        )
        ar = np.arange(self.L)[:, None]

        def t(key):
            return torch.as_tensor(self.buf[key][ar, idx], device=self.device)

        return (
            t("observations"),
            t("actions"),
            t("rewards"),
            t("terminals").float(),
            t("next_observations"),
        )

    def _autocast(self):
        return torch.autocast(self.device.split(":")[0], dtype=torch.bfloat16, enabled=self.bf16)

    def update(self) -> None:
        """One SAC gradient step for every learner (SB3's order: entropy coefficient,
        critics, actor, then the Polyak update of the target critics)."""
        with self._autocast():
            self._update()

    def _update(self) -> None:
        r = self.recipe
        obs, act, rew, term, next_obs = self._batch()
        a_pi, logp = self._pi(obs)
        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy[:, None])).mean(-1)
        self.opt_alpha.zero_grad(set_to_none=True)
        alpha_loss.sum().backward()
        self.opt_alpha.step()
        alpha = self.log_alpha.detach().exp()  # [L, 1]
        with torch.no_grad():
            a2, logp2 = self._pi(next_obs)
            q_next = self._q(self.target, next_obs, a2).min(0).values - alpha * logp2
            y = rew + (1.0 - term) * r.gamma * q_next
        q = self._q(self.critic, obs, act)
        critic_loss = 0.5 * ((q - y) ** 2).mean(-1).sum(0)  # [L]
        self.opt_critic.zero_grad(set_to_none=True)
        critic_loss.sum().backward()
        self.opt_critic.step()
        self.critic.requires_grad_(False)
        q_pi = self._q(self.critic, obs, a_pi).min(0).values
        self.critic.requires_grad_(True)
        actor_loss = (alpha * logp - q_pi).mean(-1)
        self.opt_actor.zero_grad(set_to_none=True)
        actor_loss.sum().backward()
        self.opt_actor.step()
        with torch.no_grad():
            torch._foreach_lerp_(
                list(self.target.parameters()), list(self.critic.parameters()), r.tau
            )

    # ----- per-learner checkpoints
    def _slices(self, k: int) -> dict[str, torch.Tensor]:
        out = {}
        for name, p in self._params():
            rows = [k, k + self.L] if name.startswith(("critic", "target")) else [k]
            out[name] = p.detach()[rows].cpu().clone()
            for opt in (self.opt_actor, self.opt_critic, self.opt_alpha):
                st = opt.state.get(p)
                if st:
                    out[name + ".exp_avg"] = st["exp_avg"][rows].cpu().clone()
                    out[name + ".exp_avg_sq"] = st["exp_avg_sq"][rows].cpu().clone()
                    out[name + ".step"] = st["step"].detach().cpu().clone()
        return out

    def _params(self):
        for prefix, mod in (
            ("actor", self.actor),
            ("critic", self.critic),
            ("target", self.target),
        ):
            for name, p in mod.named_parameters():
                yield f"{prefix}.{name}", p
        yield "log_alpha", self.log_alpha

    def load_slices(self, k: int, state: dict[str, torch.Tensor]) -> None:
        with torch.no_grad():
            for name, p in self._params():
                rows = [k, k + self.L] if name.startswith(("critic", "target")) else [k]
                p[rows] = state[name].to(p.device)
                for opt in (self.opt_actor, self.opt_critic, self.opt_alpha):
                    if name + ".exp_avg" in state and any(
                        p is q for g in opt.param_groups for q in g["params"]
                    ):
                        st = opt.state[p]
                        if not st:
                            st["step"] = state[name + ".step"].clone()
                            st["exp_avg"] = torch.zeros_like(p)
                            st["exp_avg_sq"] = torch.zeros_like(p)
                        st["exp_avg"][rows] = state[name + ".exp_avg"].to(p.device)
                        st["exp_avg_sq"][rows] = state[name + ".exp_avg_sq"].to(p.device)

    def save_replay(self, k: int, path: Path) -> None:
        n = int(self.size[k])
        o, a = self.obs_dims[k], self.act_dims[k]
        arrays = {
            "observations": self.buf["observations"][k, :n, :o],
            "actions": self.buf["actions"][k, :n, :a],
            "rewards": self.buf["rewards"][k, :n],
            "terminals": self.buf["terminals"][k, :n],
            "timeouts": self.buf["timeouts"][k, :n],
            "next_observations": self.buf["next_observations"][k, :n, :o],
        }
        save_npz(path, **arrays)

    def load_replay(self, k: int, path: Path) -> None:
        with np.load(path) as z:
            n = len(z["rewards"])
            o, a = self.obs_dims[k], self.act_dims[k]
            self.buf["observations"][k, :n, :o] = z["observations"]
            self.buf["actions"][k, :n, :a] = z["actions"]
            self.buf["rewards"][k, :n] = z["rewards"]
            self.buf["terminals"][k, :n] = z["terminals"]
            self.buf["timeouts"][k, :n] = z["timeouts"]
            self.buf["next_observations"][k, :n, :o] = z["next_observations"]
        self.size[k] = n
        if n and not self.buf["terminals"][k, n - 1]:
            # the episode that was running at the checkpoint is not continued: a timeout
            self.buf["timeouts"][k, n - 1] = True


def _seed(seed: int, env_name: str, stream: str) -> int:
    return zlib.crc32(f"{seed}/{env_name}/{stream}".encode())
