"""`kemp-export-womd`: predictions → the WOMD leaderboard's .tar.gz of MotionChallengeSubmission shards."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from kemp_cli._common import (
    CONTEXT,
    Output,
    count_bar,
    fail_on_error,
    json_option,
    out_option,
    overwrite_option,
    progress_option,
    quiet_option,
    show_progress,
    verbose_option,
    version_option,
)
from kemp_cli._exit import FastExitCommand
from kemp_metrics.score.missing import MissingReport


@click.command(cls=FastExitCommand, context_settings=CONTEXT)
@version_option
@click.argument("predictions", type=click.Path(path_type=Path))
@out_option("Output archive (*.tar.gz).")
@click.option("--account-name", required=True, help="The leaderboard account (e-mail) submitting.")
@click.option("--method-name", "method_name", required=True, help="Unique method name shown on the leaderboard.")
@click.option("--author", "authors", multiple=True, required=True, help="An author (repeatable, in order).")
@click.option("--affiliation", required=True, help="The authors' affiliation.")
@click.option("--description", default="", help="A short description of the method.")
@click.option("--method-link", default="", help="Link to a paper or code (http(s) URL).")
@click.option("--uses-lidar-data", type=click.BOOL, required=True, metavar="yes|no",
              help="Whether the method uses the lidar data.")
@click.option("--uses-camera-data", type=click.BOOL, required=True, metavar="yes|no",
              help="Whether the method uses the camera data.")
@click.option("--uses-public-model-pretraining", type=click.BOOL, required=True, metavar="yes|no",
              help="Whether the method uses publicly available pretrained models.")
@click.option("--num-model-parameters", required=True, help="Model size, e.g. 200K or 65M.")
@click.option("--public-model-name", "public_model_names", multiple=True,
              help="A public pretrained model used (repeatable; required with pretraining).")
@click.option("--ground-truth", "-g", "ground_truth", multiple=True, type=click.Path(path_type=Path),
              help="Check the predictions against these scenario files or shard folder first (repeatable).")
@click.option("--allow-missing", is_flag=True, help="With --ground-truth: export even if agents are missing.")
@click.option("--scenarios-per-shard", type=click.IntRange(min=1), default=2000, show_default=True,
              help="Scenarios per serialized submission in the archive.")
@overwrite_option("Replace an existing archive.")
@json_option("Write what was written (archive, scenarios, shards, bytes, missing agents)")
@progress_option
@quiet_option
@verbose_option
def main(predictions: Path, out: Path, account_name: str, method_name: str, authors: tuple[str, ...],
         affiliation: str, description: str, method_link: str, uses_lidar_data: bool, uses_camera_data: bool,
         uses_public_model_pretraining: bool, num_model_parameters: str, public_model_names: tuple[str, ...],
         ground_truth: tuple[Path, ...], allow_missing: bool, scenarios_per_shard: int, overwrite: bool,
         json_path: Path | None, progress: bool | None, quiet: bool) -> None:
    """Write PREDICTIONS (Parquet or a submission) as a leaderboard submission archive.

    \b
    Example:
      kemp-export-womd test_preds.parquet --out submission.tar.gz --account-name me@lab.org \\
        --method-name KEMP --author "A. Author" --affiliation Lab --uses-lidar-data no \\
        --uses-camera-data no --uses-public-model-pretraining no --num-model-parameters 65M
    """
    from kemp_metrics.io.womd.submission import SubmissionMetadata
    from kemp_metrics.score.export import export_womd

    output = Output(quiet, json_path)
    with fail_on_error():
        metadata = SubmissionMetadata(
            account_name=account_name, unique_method_name=method_name, authors=authors, affiliation=affiliation,
            description=description, method_link=method_link, uses_lidar_data=uses_lidar_data,
            uses_camera_data=uses_camera_data, uses_public_model_pretraining=uses_public_model_pretraining,
            num_model_parameters=num_model_parameters, public_model_names=public_model_names,
        )
        with count_bar(desc="writing", unit="scenario", disable=not show_progress(progress, quiet)) as update:
            result = export_womd(predictions, out, metadata, ground_truth=ground_truth or None,
                                 allow_missing=allow_missing, scenarios_per_shard=scenarios_per_shard,
                                 overwrite=overwrite, progress=update)
        output.json(result.to_dict())
    output.say(result.describe())
    missing = result.missing
    if missing:
        if not isinstance(missing, MissingReport):
            raise TypeError(f"export_womd's result.missing is a {type(missing).__name__}, not a MissingReport")
        output.note(f"missing from the predictions: {missing.describe()}")


if __name__ == "__main__":
    sys.exit(main())
