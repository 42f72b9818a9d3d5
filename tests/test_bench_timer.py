"""scripts/bench_detect.py's stage timer: each stage's own seconds, without those it calls."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import recon.detect_image as detect_module

_PATH = Path(__file__).resolve().parent.parent / "scripts" / "bench_detect.py"


def _bench_detect():
    spec = importlib.util.spec_from_file_location("bench_detect", _PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class _Clock:
    """A perf_counter that moves only when told."""

    def __init__(self) -> None:
        self.now = 0.0

    def perf_counter(self) -> float:
        return self.now


def test_stage_timer_counts_each_stage_without_the_stages_it_calls(monkeypatch):
    bench = _bench_detect()
    clock = _Clock()
    monkeypatch.setattr(bench, "time", clock)

    def report():
        clock.now += 5.0

    def fine():
        clock.now += 2.0
        detect_module._report()  # through the module, as the pipeline calls it
        clock.now += 1.0

    monkeypatch.setattr(detect_module, "_report", report)
    monkeypatch.setattr(detect_module, "_fine", fine)
    seconds: dict[str, float] = {}
    with bench.stage_timer(seconds):
        detect_module._fine()
        detect_module._report()
    assert seconds == {"passes of a moved grid": 3.0, "reported pass": 10.0}
    # Left as it was found.
    assert detect_module._fine is fine and detect_module._report is report
    shares = bench._shares(seconds, 20.0)
    assert shares["reported pass"] == 0.5 and shares["passes of a moved grid"] == 0.15
    assert shares["rest"] == 0.35
