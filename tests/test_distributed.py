"""Distributed training under torchrun (gloo on CPU): the ranks hold identical weights after each step."""
import json
import os
import subprocess
import sys

import torch

from ver_model.train.device import close_distributed


def _why(r) -> str:
    """A failed torchrun's cause: each rank's error lines (a C++ abort's `what()` comes long before the
    launcher's summary, which is all the last 2,000 characters hold), then the summary's end."""
    cause = [l for l in r.stderr.splitlines() if any(k in l for k in ("terminate", "what()", "Error", "error:"))]
    return "\n".join(cause[:40]) + "\n...\n" + r.stderr[-1500:]


def test_close_distributed_destroys_the_group_and_is_a_no_op_without_one(tmp_path):
    torch.distributed.init_process_group("gloo", init_method=f"file://{tmp_path / 'store'}", rank=0, world_size=1)
    assert torch.distributed.is_initialized()
    close_distributed()
    assert not torch.distributed.is_initialized()
    close_distributed()                                   # nothing to close: no error


def test_end_distributed_run_flushes_and_ends_a_gloo_rank_and_is_a_no_op_without_a_group(tmp_path):
    """Under gloo the process ends with status 0 at end_distributed_run, what it printed before (buffered, a pipe)
    flushed and nothing after it run; without a process group it returns."""
    code = (
        "import sys, torch\n"
        "from ver_model.train.device import end_distributed_run\n"
        "end_distributed_run()\n"
        "print('no group: returned')\n"
        f"torch.distributed.init_process_group('gloo', init_method='file://{tmp_path / 'store'}', rank=0, world_size=1)\n"
        "print('before')\n"
        "print('to stderr', file=sys.stderr)\n"
        "end_distributed_run()\n"
        "print('after')\n"
        "raise SystemExit(3)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["no", "group:", "returned", "before"] and "to stderr" in r.stderr


def test_two_ranks_stay_in_sync_during_perception_training(tiny_dataset, tmp_path):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                        "scripts/train_perception.py", "--config", "tiny", "--data", str(tiny_dataset), "--out", str(tmp_path / "ddp"),
                        "train.steps=3", "train.log_every=1", "train.check_sync=true"],
                       capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, _why(r)
    log = [json.loads(l) for l in (tmp_path / "ddp" / "log.jsonl").read_text().splitlines()]
    assert [x["step"] for x in log] == [1, 2, 3]
    assert all(x["ranks_in_sync"] for x in log)
    assert "world size 2" in r.stdout


def test_two_ranks_stay_in_sync_during_navigation_training(benchmark_dir, tmp_path):
    from tests.nav_helpers import write_random_features

    feats = write_random_features(benchmark_dir, "val_unseen", tmp_path / "feats")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                        "scripts/train_nav.py", "--data", str(benchmark_dir), "--split", "val_unseen", "--features", str(feats),
                        "--dataset", "r2r", "reverie", "--out", str(tmp_path / "nav"), "--pretrain-steps", "3", "--steps", "2",
                        "--batch", "2", "--pretrain-batch", "2", "--dim", "16", "--device", "cpu", "--check-sync"],
                       capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, _why(r)
    for stage, folder, n in (("pretrain", tmp_path / "nav" / "pretrain", 3), ("dagger", tmp_path / "nav", 2)):
        log = [json.loads(l) for l in (folder / "log.jsonl").read_text().splitlines()]
        assert [x["step"] for x in log] == list(range(1, n + 1)) and all(x["stage"] == stage for x in log)
        assert all(x["world_size"] == 2 and x["ranks_in_sync"] for x in log)
