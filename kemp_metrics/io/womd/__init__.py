"""WOMD predictions (Parquet, MotionChallengeSubmission), submissions and ground truth: see `kemp_metrics.io`."""
