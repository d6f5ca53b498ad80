"""Which columns of each table the report shows, and their headers."""

SCORE_COLS = {
    "dataset": "dataset",
    "label": "model",
    "seeds": "seeds",
    "score_target": "headline target",
    "score_mean": "score",
    "score_std": "± std",
    "score_ci_low": "CI low",
    "score_ci_high": "CI high",
    "score_of_dataset_best_mean": "of dataset best",
    "at_paper": "at paper target",
    "at_paper_low": "at paper low target",
    "at_data_best": "at data best",
    "at_best": "best target (after the fact)",
    "best_target": "at target",
}
BEST_COLS = {
    "dataset": "dataset",
    "label": "model",
    "seeds": "seeds",
    "checkpoints": "steps kept",
    "score_target": "headline target",
    "final_mean": "final weights",
    "final_std": "± std",
    "best_mean": "best checkpoint (optimistic)",
    "best_std": "± std",
    "best_steps": "chosen step per seed",
    "held_out_gain": "held-out gain",
    "held_out_ci_low": "CI low",
    "held_out_ci_high": "CI high",
}
BOUND_COLS = {
    "dataset": "dataset",
    "label": "model",
    "classification": "class",
    "rise": "rise",
    "rise_ci_low": "rise CI low",
    "rise_ci_high": "rise CI high",
    "data_spread": "data best − mean",
    "shape": "shape",
    "g_star": "g* (norm.)",
    "g_star_ci_low": "CI low",
    "g_star_ci_high": "CI high",
    "g_star_raw": "g* (raw)",
    "g_star_of_dataset_best": "g* / best",
    "controllable_low": "controllable from",
    "controllable_high": "to",
    "rising_slope": "slope to g*",
    "slope": "slope",
    "spearman": "Spearman ρ",
    "tracking_error": "tracking error",
    "r2": "R²",
}
DIFF_COLS = {
    "diff": "A − B",
    "ci_low": "CI low",
    "ci_high": "CI high",
    "p": "p",
    "seeds_a": "seeds A",
    "seeds_b": "seeds B",
    "pairs": "pairs",
    "paired": "paired",
}
COMPARE_COLS = {
    "dataset": "dataset",
    "a": "A",
    "b": "B",
    "target": "target",
    "score_a": "score A",
    "score_b": "score B",
    **DIFF_COLS,
    "relative_diff": "(A − B) / B",
    "train_speed_ratio": "train speed A / B",
}
TWIN_COLS = {"dataset": "dataset", "label": "model", "twin": "twin", "target": "target"}
TWIN_COLS |= DIFF_COLS
AGG_COLS = {
    "model": "model",
    "metric": "metric",
    "value": "value",
    "ci_low": "CI low",
    "ci_high": "CI high",
    "tasks": "datasets",
    "runs_per_task": "runs each",
}
IMPROVE_COLS = {"a": "X", "b": "Y", "p_improvement": "P(X > Y)", "ci_low": "CI low"}
IMPROVE_COLS |= {"ci_high": "CI high"}
COST_COLS = {
    "dataset": "dataset",
    "label": "model",
    "parameters": "parameters",
    "targets_per_step": "action targets / step",
    "targets_seen": "targets seen",
    "train_steps_per_s": "train steps/s",
    "train_wall_s_mean": "train wall s",
    "eval_env_steps_per_s": "eval env-steps/s",
}
