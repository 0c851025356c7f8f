"""`kemp-demo`: the bundled fixtures end to end: preprocess → train a tiny KEMP (~1 min, CPU) → predict →
score beside the constant-velocity baseline → pictures (kemp_viz.demo, docs/viz.md). A fixed number of
training steps: the same output on every machine."""

from __future__ import annotations

from pathlib import Path

import click

from kemp_cli._common import fail_on_error
from kemp_viz.demo import DEMO_STEPS


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="kemp")
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=Path("out/demo"), show_default=True,
              help="Output folder (new, empty, or an earlier kemp-demo output, which is replaced).")
@click.option("--steps", type=click.IntRange(min=1), default=DEMO_STEPS, show_default=True,
              help="Training steps (about a minute on one core; the output does not depend on the machine).")
@click.option("--threads", type=int, default=1, show_default=True,
              help="torch threads (1 is fastest on a shared 2-core machine).")
@click.option("--quiet", "-q", is_flag=True, help="Print only where everything was written.")
def main(out_dir: Path, steps: int, threads: int, quiet: bool) -> None:
    """Run kemp end to end on the bundled WOMD fixtures; no downloads, no arguments needed.

    \b
    Example:
      kemp-demo                       # ~1.5 minutes; writes out/demo/
      kemp-demo --steps 200 --out /tmp/demo -q
    """
    with fail_on_error():
        for extra, module in (("model", "torch"), ("viz", "matplotlib")):
            try:
                __import__(module)
            except ImportError:
                raise RuntimeError(f"kemp-demo needs {module}, the optional '{extra}' extra: "
                                   f"pip install 'kemp[{extra}]'") from None
        if threads < 1:
            raise ValueError(f"--threads must be >= 1, got {threads}")
        from kemp_viz.demo import run_demo

        result = run_demo(out_dir, steps=steps, threads=threads, echo=None if quiet else click.echo)
    click.echo(f"wrote {result.out_dir}/ in {result.total_seconds:.0f} s ({result.train_steps} training steps in "
               f"{result.train_seconds:.0f} s): shards {result.shards}, run {result.run_dir}, predictions "
               f"{result.predictions} and {result.baseline_predictions}, metrics {result.tables}, "
               f"pictures {', '.join(result.pictures)}")
