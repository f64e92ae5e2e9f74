"""``python -m verification run ... --resume``: a scene run killed at a random moment
and resumed, through the command line, ends with the uninterrupted run's summary and final
states bit for bit; SIGTERM writes a checkpoint and says so in one line; a finished scene is
skipped by --resume.

The scene is ``patch`` at level "test" (explicit static solves of 8^3 and 16^3 particles,
~3850 relaxation steps in the second, ~4 s, then the paper lattice's 16^3): the kill lands in
the 16^3 solve."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from dlsm import checkpoint as ckp

ROOT = Path(__file__).resolve().parents[1]
EVERY = 500  # --checkpoint-every: 7 checkpoints in the 16^3 solve
RNG = np.random.default_rng(9)  # the kill moment is random but reproducible


def command(results: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "verification", "run", "patch", "--level", "test",
            "--results", str(results), "--checkpoint-every", str(EVERY), "--keep-checkpoints",
            *extra]


def start(results: Path, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(command(results, *extra), cwd=ROOT, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def wait_for(cond, proc: subprocess.Popen, what: str, limit_s: float = 60.0) -> None:
    t0 = time.monotonic()
    while not cond():
        assert proc.poll() is None, f"the run ended before {what}: {proc.communicate()}"
        assert time.monotonic() - t0 < limit_s, f"no {what} after {limit_s} s"
        time.sleep(0.02)


def messages(err: str) -> list[str]:
    """stderr lines without the progress bar (which redraws itself with carriage returns) and
    the start-up note on compiling the kernels (printed when that is slow, before any run)."""
    parts = re.split(r"[\r\n]", err)
    return [p.strip() for p in parts if p.strip() and not p.startswith("dlsm quasi-static [")
            and not p.startswith("verification: numba kernels")]


def state_arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files if k.startswith(("state.", "scalar.", "extra."))}


def comparable(summary: dict) -> dict:
    """A summary without what a resumed run cannot repeat: wall times (and the notes that
    carry them) and the run's finishing time (a wall-clock minute: two runs straddling a
    minute differ there)."""
    conv = [{k: v for k, v in row.items() if k != "wall_s"} for row in summary["convergence"]]
    methods = {m: {k: v for k, v in s.items() if k != "wall_s"} for m, s in summary["methods"].items()}
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d", summary["run"]["finished"])
    run = {k: v for k, v in summary["run"].items() if k != "finished"}
    return {"metrics": summary["metrics"], "tolerances": summary["tolerances"],
            "passed": summary["passed"], "convergence": conv, "methods": methods,
            "run": run, "files": summary["files"]}


def test_killed_terminated_and_resumed_run_is_bit_for_bit_the_uninterrupted_one(tmp_path):
    # the uninterrupted run, alongside (one numba thread each: 8000 particles < parallel_min)
    ref_proc = start(tmp_path / "uninterrupted")
    reference = tmp_path / "uninterrupted" / "patch" / "test"
    tmp_path = tmp_path / "interrupted"
    out_dir = tmp_path / "patch" / "test"
    ck_dir = out_dir / "checkpoints"

    # 1. SIGKILL (nothing can be written) at a random moment after the first checkpoint
    proc = start(tmp_path)
    wait_for(lambda: any(ck_dir.glob("*.npz")), proc, "the first checkpoint")
    time.sleep(float(RNG.uniform(0.0, 1.5)))  # inside the 16^3 solve (~4 s)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert not (out_dir / "summary.json").exists(), "the run finished before the kill"
    assert (ck_dir / "run.json").exists()

    # 2. resume, and SIGTERM it once it has written a checkpoint of the 16^3 solve itself
    n16 = ck_dir / "n16.npz"
    before = n16.stat().st_mtime_ns if n16.exists() else 0
    proc = start(tmp_path, "--resume")
    wait_for(lambda: n16.exists() and n16.stat().st_mtime_ns != before, proc,
             "a checkpoint of the resumed 16^3 solve")
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err
    lines = messages(err)
    assert len(lines) == 1, lines  # one line: the signal, the step and where its checkpoint is
    m = re.match(r"dlsm: SIGTERM received: checkpoint at step (\d+) of .* written to (.*)$", lines[0])
    assert m, lines[0]
    assert Path(m.group(2)) == n16
    ck = ckp.read_checkpoint(n16)
    assert ck.state.steps == int(m.group(1)) and ck.partial is not None  # written at the signal
    assert not (out_dir / "summary.json").exists()

    # 3. resume to the end: the same summary and final states as the uninterrupted run
    proc = start(tmp_path, "--resume")
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    _, ref_err = ref_proc.communicate(timeout=300)
    assert ref_proc.returncode == 0, ref_err
    ref = json.loads((reference / "summary.json").read_text())
    got = json.loads((out_dir / "summary.json").read_text())
    assert comparable(got) == comparable(ref)  # JSON floats are repr: equal text = equal bits
    assert any("resumed from checkpoints" in n for n in got["notes"])
    for name in ("n8.npz", "n16.npz"):
        a, b = state_arrays(ck_dir / name), state_arrays(reference / "checkpoints" / name)
        assert a.keys() == b.keys() and len(a) > 20
        for k in a:
            assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), f"{name}: {k} differs"
    assert not (ck_dir / "run.json").exists()  # the scene is finished
    assert not [p for p in out_dir.rglob(".*")], "temporary files left behind"

    # 4. a finished scene is skipped by --resume (its saved verdict printed); the summary stays
    t_summary = (out_dir / "summary.json").stat().st_mtime_ns
    proc = start(tmp_path, "--resume")
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "PASSED (finished earlier" in out and "skipped by --resume" in out
    assert (out_dir / "summary.json").stat().st_mtime_ns == t_summary


def test_resume_refuses_checkpoints_of_a_run_with_other_options(tmp_path):
    """A run in progress with --nu 0.2 cannot be resumed as a run with the default nu: one line,
    exit 2, nothing removed."""
    from verification.runner import main, run_record
    from dlsm.io import write_summary

    ck_dir = tmp_path / "patch" / "test" / "checkpoints"
    write_summary(ck_dir / "run.json", run_record("test", None, {"nu": 0.2}, "explicit"))
    proc = subprocess.run(command(tmp_path, "--resume"), cwd=ROOT, capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=120)
    assert proc.returncode == 2
    lines = messages(proc.stderr)
    assert len(lines) == 1 and "other options" in lines[0], proc.stderr
    assert (ck_dir / "run.json").exists()
    assert main(["run", "patch", "--level", "test", "--checkpoint-every", "-1"]) == 2
