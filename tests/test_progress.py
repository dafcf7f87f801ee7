"""Progress that reads in a log (ver_sim/progress.py): tqdm's redrawn bar on a terminal; into a file, one plain line
at every 5% of the total (a line a minute where the total is unknown), never a carriage return."""
import io
import subprocess
import sys

from ver_sim.progress import progress


class _Stream(io.StringIO):
    def __init__(self, tty: bool):
        super().__init__()
        self.tty = tty

    def isatty(self) -> bool:
        return self.tty


def test_a_log_gets_a_line_every_five_percent():
    out = _Stream(tty=False)
    for _ in progress(range(1000), desc="houses", unit="house", file=out):
        pass
    lines = out.getvalue().split("\n")
    assert "\r" not in out.getvalue() and lines[-1] == ""
    assert len(lines) - 1 == 21 + 1                       # 0%, 5%, ..., 100%, and the closing line
    assert lines[0].startswith("houses:   0% 0/1000") and lines[-2].startswith("houses: 100% 1000/1000")


def test_a_resumed_bar_counts_from_its_start():
    out = _Stream(tty=False)
    with progress(total=200, initial=50, desc="train", unit="step", file=out) as bar:
        for _ in range(150):
            bar.update()
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("train:  25% 50/200") and lines[-1].startswith("train: 100% 200/200")
    assert len(lines) <= 1 + 150 // 10 + 1


def test_a_postfix_set_every_step_waits_for_the_next_line():
    """A training loop sets the loss as the bar's postfix at every step: still a line every 5%, each with the
    latest postfix."""
    out = _Stream(tty=False)
    with progress(total=300, desc="train", unit="step", file=out) as bar:
        for i in range(300):
            bar.update()
            bar.set_postfix(loss=f"{i:.3f}")
    lines = out.getvalue().splitlines()
    assert len(lines) <= 22 and "loss=299.000" in lines[-1]


def test_a_terminal_keeps_the_redrawn_bar():
    out = _Stream(tty=True)
    for _ in progress(range(50), desc="x", file=out, mininterval=0):
        pass
    assert "\r" in out.getvalue()


def test_a_command_writing_into_a_file_logs_lines(tmp_path):
    """make_scenes.py with its output in a file, as the demo's logs and CI see it: lines, no redraws."""
    log = tmp_path / "log.txt"
    with open(log, "w") as f:
        r = subprocess.run([sys.executable, "scripts/make_scenes.py", "--out", str(tmp_path / "s"), "--houses", "2",
                            "--seed", "7"], stdout=f, stderr=subprocess.STDOUT, timeout=300)
    assert r.returncode == 0
    text = log.read_text()
    assert "\r" not in text and "houses: 100% 2/2" in text
