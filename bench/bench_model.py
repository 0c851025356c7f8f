"""Benchmark: the KEMP model on the CPU at its default sizes: data loading, training and inference.

    python bench/bench_model.py [--workdir DIR] [--scenarios 40] [--steps 40] [--batch-size 32] [--threads 2]
                                [--variants KEMP-I-LSTM,...] [--train-minutes M] [--json FILE]

Generates synthetic WOMD scenarios (kemp_data.womd.synthetic: 48 tracks, 8 prediction targets and ~8,000 map
points each) into shards with the default vectorize config (64 neighbours, 256 map segments of 20 points),
reused from --workdir when already there. Then, each in a fresh process (so that peak RSS is its own):

- data loader: samples/s of the shuffled training stream (ShardDataset → DataLoader, batches of
  --batch-size, the model's default 16 neighbours / 64 segments), 4 epochs, with 0 and 2 workers (persistent
  across the epochs, as kemp-train keeps them);
- training, per variant at the default model size: optimizer steps/s and samples/s (forward, the loss,
  backward, Adam; batches prepared in advance, so the loader is not counted) and the peak RSS of the run;
- inference: samples/s of the predict path's model + NMS (12 candidates → 6) under no_grad, batch 64.

With --train-minutes M it also trains the default KEMP-I-LSTM for M minutes on the generated scenarios and
scores it and the constant-velocity baseline with kemp-score on held-out generated scenarios.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = ("KEMP-I-LSTM", "KEMP-I-MLP", "KEMP-S", "LSTM", "MLP")
SCENARIO = {"num_tracks": 48, "num_map_points": 8000, "num_to_predict": 8}


def make_shards(workdir: Path, name: str, seeds: range) -> Path:
    """Synthetic WOMD scenarios (4 per file) → a shard folder, cached."""
    from kemp_data.conversion import ConversionOptions, convert_womd
    from kemp_data.womd.synthetic import write_synthetic_file

    out = workdir / f"{name}-shards"
    if (out / "manifest.json").exists():
        return out
    raw = workdir / f"{name}-raw"
    raw.mkdir(parents=True, exist_ok=True)
    seeds = list(seeds)
    chunks = [seeds[i : i + 4] for i in range(0, len(seeds), 4)]
    for i, chunk in enumerate(chunks):
        write_synthetic_file(raw / f"synthetic.tfrecord-{i:05d}-of-{len(chunks):05d}", chunk, **SCENARIO)
    convert_womd([raw], out, options=ConversionOptions(overwrite=True))
    return out


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: kB


# ------------------------------------------------------------------------------------------------
# Child measurements (one per process)
# ------------------------------------------------------------------------------------------------
def child_loader(shards: Path, batch_size: int, workers: int) -> dict:
    from kemp_model.config import ModelConfig
    from kemp_model.data import ShardDataset, make_loader

    cfg = ModelConfig()
    ds = ShardDataset([shards], batch_size, shuffle=True, seed=0, max_neighbors=cfg.max_neighbors,
                      max_map_segments=cfg.max_map_segments)
    n, start = 0, time.perf_counter()
    loader = make_loader(ds, workers, persistent=True)  # as kemp-train does: workers live across epochs
    for epoch in range(4):
        ds.set_epoch(epoch)
        for batch in loader:
            n += len(batch["fut_xy"])
    seconds = time.perf_counter() - start
    return {"samples": n, "seconds": seconds, "samples_per_s": n / seconds, "peak_rss_mb": peak_rss_mb()}


def child_train(shards: Path, variant: str, batch_size: int, steps: int) -> dict:
    import torch

    from kemp_model.config import ModelConfig
    from kemp_model.data import ShardDataset
    from kemp_model.losses import kemp_loss
    from kemp_model.model import INPUT_COLUMNS, KempModel

    cfg = ModelConfig(variant=variant)
    torch.manual_seed(0)
    model = KempModel(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=3e-4)
    ds = ShardDataset([shards], batch_size, shuffle=True, max_neighbors=cfg.max_neighbors,
                      max_map_segments=cfg.max_map_segments)
    batches = [b for b in ds if len(b["fut_xy"]) == batch_size][:8]
    keys = (*INPUT_COLUMNS, "fut_xy", "fut_valid")
    batches = [{k: b[k] for k in keys} for b in batches]

    def step(b: dict) -> None:
        pred = model(b)
        loss = kemp_loss(pred, b["fut_xy"], b["fut_valid"], separable=cfg.separable).total
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    for b in batches[:3]:  # warm-up
        step(b)
    start = time.perf_counter()
    for i in range(steps):
        step(batches[i % len(batches)])
    train_s = time.perf_counter() - start

    from kemp_model.predict import ModelPredictor

    model.eval()
    predictor = ModelPredictor([model], torch.device("cpu"))
    infer = [b for b in ShardDataset([shards], 64, max_neighbors=cfg.max_neighbors,
                                     max_map_segments=cfg.max_map_segments)][:6]
    predictor(infer[0])
    start, n = time.perf_counter(), 0
    for b in infer:
        predictor(b)
        n += len(b["fut_xy"])
    infer_s = time.perf_counter() - start
    return {"variant": variant, "num_keyframes": cfg.num_keyframes, "parameters": model.num_parameters(),
            "steps_per_s": steps / train_s, "train_samples_per_s": steps * batch_size / train_s,
            "infer_samples_per_s": n / infer_s, "peak_rss_mb": peak_rss_mb()}


def child_quality(train_shards: Path, test_shards: Path, workdir: Path, minutes: float, batch_size: int) -> dict:
    """Train the default KEMP-I-LSTM for `minutes`, then kemp-score it and the baseline on held-out data."""
    import shutil

    from kemp_metrics.score.womd import score_womd
    from kemp_model.config import TrainConfig
    from kemp_model.data import ShardDataset
    from kemp_model.losses import kemp_loss
    from kemp_model.predict import predict, predict_constant_velocity
    from kemp_model.train import model_config_for_shards, train

    cfg = model_config_for_shards([train_shards])
    # Calibrate the number of steps to the time budget with a few timed steps.
    from kemp_model.model import KempModel

    model, batch = KempModel(cfg), next(iter(ShardDataset([train_shards], batch_size, shuffle=True)))
    start = time.perf_counter()
    for _ in range(5):
        kemp_loss(model(batch), batch["fut_xy"], batch["fut_valid"], separable=False).total.backward()
    per_step = (time.perf_counter() - start) / 5 * 1.3  # + Adam and data
    steps = max(10, int(minutes * 60 / per_step))
    run = workdir / "quality-run"
    shutil.rmtree(run, ignore_errors=True)
    tc = TrainConfig(batch_size=batch_size, max_steps=steps, log_every=max(steps // 10, 1), val_every=0,
                     checkpoint_every=0, device="cpu")
    start = time.perf_counter()
    train([train_shards], run, cfg, tc, echo=lambda line: print(line, file=sys.stderr, flush=True))
    train_s = time.perf_counter() - start
    out = {}
    for name, make in (("KEMP-I-LSTM", lambda p: predict([run / "last.pt"], [test_shards], p, device="cpu",
                                                          overwrite=True)),
                       ("constant velocity", lambda p: predict_constant_velocity([test_shards], p, overwrite=True))):
        path = workdir / f"quality-{name.replace(' ', '-')}.parquet"
        make(path)
        s = score_womd(path, [test_shards]).metrics.summary
        out[name] = {k: float(s[k]) for k in ("min_ade", "min_fde", "miss_rate", "map", "soft_map")}
    return {"steps": steps, "train_s": train_s, "scores": out}


# ------------------------------------------------------------------------------------------------
def run_child(args: list[str], threads: int) -> dict:
    env_cmd = [sys.executable, __file__, "--_child", json.dumps(args), "--threads", str(threads)]
    proc = subprocess.run(env_cmd, capture_output=True, text=True, check=False)
    if proc.returncode:
        raise SystemExit(f"child {args} failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/kemp-bench-model"))
    ap.add_argument("--scenarios", type=int, default=40, help="training scenarios (8 samples each)")
    ap.add_argument("--steps", type=int, default=40, help="timed training steps per variant")
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--train-minutes", type=float, default=0.0, help="also train and score against the baseline")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--_child", help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args._child:
        import torch

        torch.set_num_threads(args.threads)
        kind, *rest = json.loads(args._child)
        if kind == "loader":
            result = child_loader(Path(rest[0]), int(rest[1]), int(rest[2]))
        elif kind == "train":
            result = child_train(Path(rest[0]), rest[1], int(rest[2]), int(rest[3]))
        else:
            result = child_quality(Path(rest[0]), Path(rest[1]), Path(rest[2]), float(rest[3]), int(rest[4]))
        print(json.dumps(result))
        return

    import torch

    args.workdir.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    shards = make_shards(args.workdir, f"train{args.scenarios}", range(1000, 1000 + args.scenarios))
    manifest = json.loads((shards / "manifest.json").read_text())
    print(f"shards: {manifest['totals']['samples']} samples of {manifest['totals']['scenarios']} scenarios in "
          f"{len(manifest['shards'])} shards ({time.perf_counter() - t:.1f} s to make or find)")
    print(f"machine: {platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads by default; "
          f"measured with {args.threads}; torch {torch.__version__}")

    report: dict = {"threads": args.threads, "batch_size": args.batch_size, "loader": [], "train": []}
    print(f"\ndata loader (shuffled, batch {args.batch_size}, 16 neighbours / 64 segments kept)")
    print(f"{'workers':>7}  {'samples/s':>9}  {'peak RSS MB':>11}")
    for workers in (0, 2):
        r = run_child(["loader", str(shards), args.batch_size, workers], args.threads)
        report["loader"].append({"workers": workers, **r})
        print(f"{workers:>7}  {r['samples_per_s']:>9.0f}  {r['peak_rss_mb']:>11.0f}")

    print(f"\ntraining (batch {args.batch_size}, {args.steps} steps) and inference (batch 64, NMS 12 → 6), "
          f"default sizes")
    print(f"{'variant':<12} {'k':>2} {'params':>8} {'steps/s':>8} {'train samples/s':>15} {'infer samples/s':>15} "
          f"{'peak RSS MB':>11}")
    for variant in args.variants.split(","):
        r = run_child(["train", str(shards), variant, args.batch_size, args.steps], args.threads)
        report["train"].append(r)
        print(f"{variant:<12} {r['num_keyframes']:>2} {r['parameters']:>8,} {r['steps_per_s']:>8.2f} "
              f"{r['train_samples_per_s']:>15.0f} {r['infer_samples_per_s']:>15.0f} {r['peak_rss_mb']:>11.0f}")

    if args.train_minutes > 0:
        n_test = max(args.scenarios // 4, 8)
        test = make_shards(args.workdir, f"heldout{n_test}", range(900_000, 900_000 + n_test))
        r = run_child(["quality", str(shards), str(test), str(args.workdir), args.train_minutes, args.batch_size],
                      args.threads)
        report["quality"] = r
        held = json.loads((test / "manifest.json").read_text())["totals"]
        print(f"\nKEMP-I-LSTM trained {r['train_s'] / 60:.1f} min ({r['steps']} steps) vs constant velocity, "
              f"kemp-score on {held['samples']} held-out samples of {held['scenarios']} scenarios (summary of the "
              f"breakdowns)")
        print(f"{'predictor':<18} {'minADE':>7} {'minFDE':>7} {'MR':>6} {'mAP':>6} {'soft mAP':>8}")
        for name, s in r["scores"].items():
            print(f"{name:<18} {s['min_ade']:>7.3f} {s['min_fde']:>7.3f} {s['miss_rate']:>6.3f} {s['map']:>6.3f} "
                  f"{s['soft_map']:>8.3f}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
