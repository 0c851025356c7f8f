"""Reading what scoring needs from files: predictions, submissions and the ground truth, for every dataset.

The same shape for each dataset: `kemp_metrics.io.womd` and `kemp_metrics.io.argoverse` each have
``predictions`` (the prediction files, read into validated arrays, and written), ``ground_truth`` (the
ground truth from raw files or shard folders, streamed scenario by scenario); WOMD also has ``submission``
(the leaderboard's MotionChallengeSubmission) and ``units`` (`PredictionSet`), Argoverse ``maps`` (the
drivable areas of the DAC). `kemp_metrics.io.sources` holds what they share. This layer sits between the
pure metrics (`kemp_metrics.womd`, `kemp_metrics.argoverse`: arrays in, numbers out) and scoring
(`kemp_metrics.score`: files in, results out).
"""
