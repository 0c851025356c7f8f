"""The preload of kemp-score's decode workers' fork server: importing it loads the workers' kernels.

The fork server imports it once (`kemp_metrics.score.workers.PRELOAD`), so every worker forked from it starts
with scoring's modules imported and its kernels loaded (`kemp_metrics.score.warmup.load_worker_kernels`)
instead of each worker importing and loading them itself. Nothing else imports it.
"""

from __future__ import annotations

from kemp_metrics.score.warmup import load_worker_kernels

LOADED = load_worker_kernels()  # whether the kernels were loaded (False on a cold cache)
