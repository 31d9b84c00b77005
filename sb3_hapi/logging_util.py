"""What a fit reports to the SB3 logger (``hapi/...`` and ``time/...`` keys)."""

from __future__ import annotations

from stable_baselines3.common.logger import Logger

from sb3_hapi.core.stages import FitResult

__all__ = ["record_fit"]


def record_fit(logger: Logger, result: FitResult, n_samples: int, timings: dict[str, float]) -> None:
    """Record the tree's size, the diagnostics, the model-based choice, the stage times of ``result`` (``time/fit_<stage>``)
    and the model's collection and online times (``timings``)."""
    tree = result.tree
    thresholds = [n.threshold for n in tree.nodes if not n.is_last]
    logger.record("hapi/tree_nodes", len(tree))
    logger.record("hapi/samples", n_samples)
    logger.record("hapi/iterations", sum(n.info.iterations for n in tree.nodes))
    logger.record("hapi/features", max(n.q_function.features.n_features for n in tree.nodes))
    logger.record("hapi/tree_stop", tree.stop_reason or "flat")  # why Algorithm 1 stopped growing the tree
    for key, value in result.diagnostics.items():
        logger.record(key, value)
    if thresholds:
        logger.record("hapi/first_threshold", thresholds[0])
        logger.record("hapi/last_threshold", thresholds[-1])
    if result.selection_report:
        chosen = next(c for c in result.selection_report if c["chosen"])
        logger.record("hapi/selected_candidate", result.selection_report.index(chosen))
        logger.record("hapi/selected_beta", float("nan") if chosen["beta"] is None else chosen["beta"])  # nan: flat
        logger.record("hapi/selected_width_scale", chosen["width_scale"])
        logger.record("hapi/selected_gamma", float("nan") if chosen.get("gamma") is None else chosen["gamma"])  # nan: own
        if chosen["predicted_steps"] is not None:
            logger.record("hapi/predicted_steps", chosen["predicted_steps"])
    logger.record("time/fit_s", result.timings.get("total_s", 0.0))
    # Each stage of this fit (FitResult.timings: root_s, tree_s or candidates_s with candidate_<i>_s, selection_s,
    # model_s, rollouts_s, refit_s, diagnostics_s, ...), so TensorBoard shows where a long fit spent its time.
    for stage, seconds in result.timings.items():
        if stage != "total_s":
            logger.record(f"time/fit_{stage}", seconds)
    logger.record("time/collection_s", timings.get("collection_s", 0.0))
    logger.record("time/online_s", timings.get("online_s", 0.0))  # the online estimate's re-solves during collection
