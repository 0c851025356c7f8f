"""kemp-score's steps on one tiny synthetic scenario, before the real work: to compile or load its kernels early.

Two callers: the compile-ahead helper of a first run (``kemp_cli._warm``: decoded with the protobuf reference
decoder, so that it compiles every kernel after the wire decoder, evaluation included, while the command
compiles the decoder) and the fork server of the decode workers (`load_worker_kernels`, through
`kemp_metrics.score.worker_kernels`: each worker forked from it starts with its kernels loaded).
"""

from __future__ import annotations

import numpy as np

from kemp_data.shards.tracks import ScenarioTracks
from kemp_data.womd import decode_scenario, decoder_in_cache
from kemp_data.womd.adapter import Decoder
from kemp_data.womd.synthetic import warm_up_payload
from kemp_metrics.io.womd.predictions import PredictionSet
from kemp_metrics.score.womd import match_scenario, to_metric_inputs
from kemp_metrics.womd import MotionMetricsConfig, aggregate_units, evaluate_units
from kemp_metrics.womd.metrics import kernels_in_cache

__all__ = ["load_worker_kernels", "warm_scoring"]


def warm_scoring(decoder: Decoder, *, evaluate: bool) -> None:
    """Decode a synthetic scenario (tracks only, with `decoder`), reduce it to its tracks, match a perfect
    prediction of its targets and pool it into the metrics' inputs; with `evaluate`, evaluate and aggregate it
    too (the metrics' kernels)."""
    tracks = ScenarioTracks.from_scene(decode_scenario(warm_up_payload(2), decoder, tracks_only=True))
    rows = tracks.tracks_to_predict
    future = tracks.states[rows][:, 15::5, :2].astype(np.float32)  # (U, 16, 2): a perfect prediction
    units, modes = len(rows), 6
    preds = PredictionSet(
        source="warm-up", kind="marginal", scenario_ids=(tracks.scenario_id,),
        unit_scenario=np.zeros(units, np.int64), track_id=tracks.track_id[rows].astype(np.int64)[:, None],
        trajectories=np.repeat(future[:, None, None], modes, axis=1), scores=np.ones((units, modes), np.float32),
        num_modes=np.full(units, modes, np.int64))
    config = MotionMetricsConfig()
    match, _ = match_scenario(preds, 0, tracks)
    gt, predictions, _ = to_metric_inputs(preds, [match], config.num_track_steps)
    if evaluate:
        aggregate_units(evaluate_units(gt, predictions, config), config)


def load_worker_kernels() -> bool:
    """In the decode workers' fork server: load the kernels a worker runs (the wire decoder's tracks-only
    variant, the Scene checks, the tracks, evaluation and aggregation) from numba's cache, so that each worker
    forked from it starts with them. Only what is in the cache: nothing where the decoder is not (on a first run
    the workers compile, as without the server), evaluation only where its kernel is. None of them is a numba
    parallel kernel (`kemp_data.jit`), so numba's threading layer, which must not start in a process that forks,
    never does. Never raises (a failure here would stop the server, and with it every worker; the work itself
    then meets and reports any real problem): returns whether the kernels were loaded."""
    if not decoder_in_cache():
        return False
    try:
        warm_scoring("numba", evaluate=kernels_in_cache())
    except Exception:  # only a head start: see the docstring
        return False
    return True
