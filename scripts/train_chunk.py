"""Train in resumable chunks that fit a bounded machine lease, the run carried between machines as files.

    # each chunk (one call on the leased GPU; the first starts the run, later ones resume it):
    python scripts/train_chunk.py run --state .chunks/curr --out $OUT --time-limit 480 --iterations 1500 \\
        -- --terrain curriculum --dynamics ours --also-train delan onn lnn_forward lnn_inverse com_lnn
    # here, after each call: the returned files become the next call's --state
    rm -rf .chunks/curr && cp -r <returned files> .chunks/curr
    # at the end: the run folder back in one piece (TensorBoard, train.log, the last checkpoint)
    python scripts/train_chunk.py unpack --state .chunks/curr --to logs/curriculum

``run`` unpacks the run folder from ``--state`` (``run.tar.part*``; none there: a new run with the
arguments after ``--``), trains with ``scripts/train.py --resume`` until ``--iterations`` in all or
``--time-limit`` seconds of training, and packs the run folder (config, logs, TensorBoard events
of every chunk and the newest checkpoint only) into parts of at most ``--part-mib`` MiB in
``--out``, with ``run.tar.json`` (the parts' names, total size and SHA-256, checked by ``unpack``) and
``chunk.json`` (iteration reached, seconds, device). A lost machine loses one chunk.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import re
import shutil
import sys
import tarfile
import time
from pathlib import Path

PART_PREFIX = "run.tar.part"
MANIFEST = "run.tar.json"
"""Written beside the parts: their names in order, the tar's size and SHA-256 (a lost or cut part
can otherwise pass as a shorter tar: one that ends where a member's header was cut)."""
CHECKPOINT = re.compile(r"model_(\d+)\.pt$")
SMALL_STATE = ["--train", "checkpoint_sim_state=False"]
"""New runs keep the simulation state out of their checkpoints: at 4096 envs it is about 57 MB and
the chunk would not fit one call's 64 MiB carry (a resumed run restarts its episodes instead).
``--train checkpoint_sim_state=True`` after ``--`` keeps it."""
CARRY_MIB = 40.0
"""Packed runs larger than this get a warning: with the project's tree they no longer fit one carry."""


def newest_checkpoint(run_dir: Path) -> Path | None:
    """The ``model_<it>.pt`` with the largest iteration in ``run_dir``, or ``None``."""
    found = [(int(m.group(1)), p) for p in run_dir.glob("model_*.pt") if (m := CHECKPOINT.search(p.name))]
    return max(found)[1] if found else None


def checkpoint_iteration(path: Path) -> int:
    return int(CHECKPOINT.search(path.name).group(1))


def pack(run_dir: Path, out: Path, part_mib: float) -> list[Path]:
    """``run_dir`` without its older checkpoints as a tar split into parts of at most ``part_mib`` MiB."""
    newest = newest_checkpoint(run_dir)
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for path in sorted(run_dir.rglob("*")):
            if path.is_file() and (CHECKPOINT.search(path.name) is None or path == newest):
                tar.add(path, arcname=str(Path(run_dir.name) / path.relative_to(run_dir)))
    data, size = buf.getvalue(), int(part_mib * 2**20)
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob(f"{PART_PREFIX}*"):
        stale.unlink()
    parts = []
    for i in range(0, len(data), size):
        part = out / f"{PART_PREFIX}{i // size:02d}"
        part.write_bytes(data[i : i + size])
        parts.append(part)
    manifest = {"parts": [p.name for p in parts], "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    (out / MANIFEST).write_text(json.dumps(manifest, indent=2))
    return parts


def _part_number(path: Path) -> int:
    suffix = path.name[len(PART_PREFIX) :]
    return int(suffix) if suffix.isdigit() else -1


def unpack(state: Path, to: Path) -> Path:
    """Join the parts in ``state`` and extract the run folder under ``to``; returns the run folder."""
    parts = sorted(state.glob(f"{PART_PREFIX}*"), key=lambda p: (_part_number(p), p.name))
    if not parts:
        raise FileNotFoundError(f"no {PART_PREFIX}* files in {state}")
    data = b"".join(p.read_bytes() for p in parts)
    if (state / MANIFEST).is_file():  # chunks packed before the manifest existed have none
        want = json.loads((state / MANIFEST).read_text())
        names = [p.name for p in parts]
        if names != want["parts"] or len(data) != want["bytes"] or hashlib.sha256(data).hexdigest() != want["sha256"]:
            raise ValueError(
                f"{state}: the parts {names} ({len(data)} bytes) are not the {want['parts']} ({want['bytes']} bytes) "
                f"that were packed, or their content changed (a part missing or cut?)"
            )
    try:
        with tarfile.open(fileobj=io.BytesIO(data), mode="r") as tar:
            names = {Path(n).parts[0] for n in tar.getnames()}
            if len(names) != 1:
                raise ValueError(f"{state}: expected one run folder in the parts, found {sorted(names)}")
            to.mkdir(parents=True, exist_ok=True)
            tar.extractall(to, filter="data")
    except tarfile.TarError as err:
        names = [p.name for p in parts]
        raise ValueError(f"{state}: the parts {names} do not form a tar (a part missing or cut?): {err}") from None
    return to / names.pop()


def run_chunk(args: argparse.Namespace) -> int:
    from pepc_warp.cli import train

    work = Path(args.work)
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    state = Path(args.state) if args.state else None
    resumed = state is not None and any(state.glob(f"{PART_PREFIX}*"))
    if resumed:
        run_dir = unpack(state, work)
        last = newest_checkpoint(run_dir)
        if last is None:
            raise SystemExit(f"{state}: the packed run has no checkpoint to resume")
        done = checkpoint_iteration(last) + 1
        argv = ["--resume", str(last)]
        if args.train_args:
            print(f"[train_chunk] resuming {run_dir.name}: the run's own config applies, ignoring {args.train_args}")
    else:
        done, argv = 0, ["--log-dir", str(work), *SMALL_STATE, *args.train_args]  # the run's own setting wins
    remaining = args.iterations - done
    if remaining <= 0:
        print(f"[train_chunk] {done} of {args.iterations} iterations done already: nothing to train")
    else:
        t0 = time.time()
        limits = ["--max-iterations", str(remaining), "--time-limit", str(args.time_limit)]
        rc = train.main([*argv, *limits, "--no-export"])
        if rc not in (0, None):
            return rc
        seconds = time.time() - t0
    runs = [p for p in work.iterdir() if p.is_dir()]
    if len(runs) != 1:
        raise SystemExit(f"[train_chunk] expected one run folder in {work}, found {runs}")
    run_dir = runs[0]
    last = newest_checkpoint(run_dir)
    out = Path(args.out)
    parts = pack(run_dir, out, args.part_mib)
    import torch

    summary = {
        "run": run_dir.name,
        "iterations_done": checkpoint_iteration(last) + 1 if last else 0,
        "iterations_target": args.iterations,
        "chunk_seconds": round(seconds, 1) if remaining > 0 else 0.0,
        "device": torch.cuda.get_device_name() if torch.cuda.is_available() else "cpu",
        "parts": [p.name for p in parts],
    }
    (out / "chunk.json").write_text(json.dumps(summary, indent=2))
    mib = sum(p.stat().st_size for p in parts) / 2**20
    if mib > CARRY_MIB:
        print(
            f"[train_chunk] warning: the packed run is {mib:.1f} MiB, more than {CARRY_MIB:.0f} MiB: with the "
            "project's tree it does not fit one call's carry (split its parts over calls)"
        )
    print(f"[train_chunk] {json.dumps(summary)}")
    return 0


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="train one chunk (starts the run when --state holds none)")
    r.add_argument("--state", default=None, help="folder with the last chunk's run.tar.part* files (may be empty)")
    r.add_argument("--out", required=True, help="folder for this chunk's parts and chunk.json")
    r.add_argument("--time-limit", type=float, required=True, help="training seconds in this chunk")
    r.add_argument("--iterations", type=int, required=True, help="PPO iterations of the whole run")
    r.add_argument("--work", default="/tmp/pepc_chunk", help="scratch folder for the run folder")
    r.add_argument("--part-mib", type=float, default=15.0, help="largest part [MiB]")
    r.add_argument("train_args", nargs="*", help="scripts/train.py arguments for a new run (after --)")
    u = sub.add_parser("unpack", help="the run folder from a chunk's parts")
    u.add_argument("--state", required=True)
    u.add_argument("--to", required=True)
    args = p.parse_args(argv)
    if args.command == "run" and (args.time_limit <= 0 or args.iterations < 1 or args.part_mib <= 0):
        p.error("--time-limit and --part-mib must be > 0 and --iterations >= 1")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.command == "unpack":
        run_dir = unpack(Path(args.state), Path(args.to))
        last = newest_checkpoint(run_dir)
        print(f"unpacked {run_dir} (newest checkpoint: {last.name if last else 'none'})")
        return 0
    return run_chunk(args)


if __name__ == "__main__":
    sys.exit(main())
