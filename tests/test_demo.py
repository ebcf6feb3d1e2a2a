"""The demo pipeline runs end to end and writes its figures (what `make demo` starts with)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

DEMO = Path(__file__).resolve().parents[1] / "pipelines" / "demo.py"


def test_demo_pipeline_writes_figures_and_store(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("demo", DEMO)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(["--out", str(tmp_path)]) == 0
    for name in ("designs_over_disc.png", "ideal_vs_observed_manga.png", "ideal_vs_observed_sami.png"):
        path = tmp_path / name
        assert path.exists() and path.stat().st_size > 10_000
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "identical: True" in capsys.readouterr().out
