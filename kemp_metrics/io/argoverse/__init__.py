"""Argoverse 1/2 predictions (Parquet, AV2 ChallengeSubmission, AV1 h5), ground truth and drivable areas: see
`kemp_metrics.io`."""
