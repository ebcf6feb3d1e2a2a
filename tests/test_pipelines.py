"""User pipelines run end to end on small inputs."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from rifs_xr.synthetic import exponential_disc, spheroid, write_tng_fits

PIPELINES = Path(__file__).resolve().parents[1] / "pipelines"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, PIPELINES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_manga_survey_pipeline_on_a_tng_directory(tmp_path, capsys):
    tng = tmp_path / "tng"
    tng.mkdir()
    write_tng_fits(exponential_disc(n_pixels=40, vlim_kms=200, delv_kms=20, galaxy_id="a"), tng / "a.fits", subid=11)
    write_tng_fits(spheroid(n_pixels=40, vlim_kms=200, delv_kms=20, galaxy_id="b"), tng / "b.fits", subid=12)
    store = tmp_path / "survey.zarr"
    module = _load("manga_survey")
    assert module.main([str(tng), "--out", str(store), "--samples", "primary", "--scheduler", "synchronous"]) == 0
    out = capsys.readouterr().out
    assert "2 galaxy sightlines -> 2 observations" in out
    from rifs_xr.survey import open_catalogue

    cat = open_catalogue(store)
    assert len(cat.table) == 2 and set(cat.table["status"]) == {"complete"}
    # a rerun resumes: nothing left to do
    assert module.main([str(tng), "--out", str(store), "--samples", "primary", "--scheduler", "synchronous"]) == 0


def test_manga_survey_pipeline_rejects_a_bad_directory(tmp_path, capsys):
    module = _load("manga_survey")
    assert module.main([str(tmp_path / "missing"), "--out", str(tmp_path / "s.zarr")]) == 2
    assert "error" in capsys.readouterr().err
    assert not (tmp_path / "s.zarr").exists()
