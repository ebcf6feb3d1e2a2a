"""Survey stores on object storage, against a real S3-compatible server (moto's server mode, started here).

* a survey written to ``s3://`` is killed mid-run (the ``rifs survey`` process SIGKILLed), rerun, verified,
  and then byte-identical (every stored key; group attributes but the timings) to a local-disk run;
* catalogue / show / verify read it through the CLI, credentials and endpoint from the environment or
  from ``--storage-options``;
* the run lock on object storage: a conditional create (two writers: exactly one wins), a lease whose
  expiry makes a lock stale (taken over by exactly one of two), refreshed while the run lasts, and a
  lost lease stops the run.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from click.testing import CliRunner

import rifs_xr
from rifs_xr.cli import main as cli
from rifs_xr.errors import StoreError
from rifs_xr.io import locate
from rifs_xr.survey import demo_survey, open_catalogue, run_survey, verify_survey
from rifs_xr.survey.lock import LOCK_FILE, Lease, acquire_lock, release_lock

moto_server = pytest.importorskip("moto.server")  # in the test extra: never skipped in CI

BUCKET = "rifs-test"
#: the CLI survey of the kill test: 3 galaxies x 2 sightlines x 2 samples = 12 observations
CLI_DEMO = ["--demo", "--n-galaxies", "3", "--sightlines", "2", "--synchronous"]
#: group attributes that record when and how long, not what (they differ between any two runs)
VOLATILE = {"rifs_written_unix", "rifs_observe_s", "rifs_attempts", "rifs_created_unix", "rifs_last_run_unix"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def s3():
    """A moto S3 server on a free port, the boto environment pointing at it, and an empty bucket."""
    logging.getLogger("werkzeug").setLevel(logging.ERROR)
    port = _free_port()
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    env = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1",
           "AWS_ENDPOINT_URL": f"http://127.0.0.1:{port}"}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        import s3fs

        s3fs.S3FileSystem.clear_instance_cache()
        fs = s3fs.S3FileSystem()
        fs.mkdir(BUCKET)
        yield {"endpoint": env["AWS_ENDPOINT_URL"], "env": env, "fs": fs}
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        server.stop()


def _rifs(*args: str, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "rifs_xr.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def _complete_groups(loc) -> int:
    n = 0
    for name in loc.listdir("obs"):
        doc = loc.read_bytes(f"obs/{name}/zarr.json")
        if doc and json.loads(doc).get("attributes", {}).get("rifs_complete") == 1:
            n += 1
    return n


def _keys(loc) -> dict[str, bytes]:
    """Every stored key of a survey store with its bytes (the lock, the root and the catalogue left out)."""
    out = {}
    for key in loc.files(""):
        if key in ("zarr.json", LOCK_FILE) or key.startswith("catalogue/"):
            continue
        out[key] = loc.read_bytes(key)
    return out


def _assert_same_store(local, remote) -> None:
    a, b = _keys(local), _keys(remote)
    assert sorted(a) == sorted(b)
    group_docs = {k for k in a if k.count("/") == 2 and k.startswith("obs/") and k.endswith("/zarr.json")}
    assert len(group_docs) > 0
    for key in a:
        if key in group_docs or key == "zarr.json":  # a group: attributes (but the timings) and consolidated metadata
            da, db = json.loads(a[key]), json.loads(b[key])
            for doc in (da, db):
                for name in VOLATILE:
                    doc["attributes"].pop(name, None)
                if "rifs_config" in doc["attributes"]:  # the resolved configuration names its own store
                    config = json.loads(doc["attributes"]["rifs_config"])
                    config["outputs"].pop("store")
                    doc["attributes"]["rifs_config"] = config
            assert da == db, key
        else:  # chunks and array / part metadata: the same bytes
            assert a[key] == b[key], f"{key} differs"


def test_killed_s3_survey_reruns_to_a_store_byte_identical_to_a_local_run(s3, tmp_path):
    url = f"s3://{BUCKET}/killed.zarr"
    loc = locate(url)
    _, plan = demo_survey(3, sightlines=2)
    assert len(plan) == 12
    local = tmp_path / "local.zarr"  # the same command, on a local disk
    made = subprocess.run([sys.executable, "-m", "rifs_xr.cli", "survey", *CLI_DEMO, "--out", str(local), "-q"],
                          capture_output=True, text=True, timeout=300)
    assert made.returncode == 0, made.stderr

    env = {**os.environ, **s3["env"]}
    proc = _rifs("survey", *CLI_DEMO, "--out", url, env=env)
    try:
        for line in proc.stderr:  # "... observations planned ..." comes right before observing
            if "observations planned" in line:
                break
        t0 = time.monotonic()
        while _complete_groups(loc) < 2 and time.monotonic() - t0 < 120 and proc.poll() is None:
            time.sleep(0.05)
        assert proc.poll() is None, "the survey ended before it could be killed"
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=60)
        proc.stdout.close()
        proc.stderr.close()
    done_before = _complete_groups(loc)
    assert 2 <= done_before < len(plan)
    assert loc.exists(LOCK_FILE)  # left behind by the killed run (same host, its pid is gone: stale)

    rerun = subprocess.run([sys.executable, "-m", "rifs_xr.cli", "survey", *CLI_DEMO, "--out", url, "-q"],
                           capture_output=True, text=True, timeout=300, env=env)
    assert rerun.returncode == 0, rerun.stderr
    assert not loc.exists(LOCK_FILE)
    verify = CliRunner().invoke(cli, ["verify", url])
    assert verify.exit_code == 0 and verify.output.startswith("OK: 12 of 12"), verify.output
    table = open_catalogue(url).table
    assert (table["status"] == "complete").all()
    _assert_same_store(locate(str(local)), loc)
    print(f"\n[s3 kill] {done_before}/12 complete when killed; rerun and verify OK; store byte-identical to local")


def test_cli_reads_an_s3_store_with_storage_options(s3, tmp_path):
    url = f"s3://{BUCKET}/small.zarr"
    galaxies, plan = demo_survey(1, sightlines=1, n_pixels=24, vlim_kms=200.0, delv_kms=20.0)
    result = run_survey(plan, url, galaxies=galaxies, client="synchronous", progress=False,
                        storage_options={"endpoint_url": s3["endpoint"]})
    assert result.ok and result.store == url
    options = json.dumps({"endpoint_url": s3["endpoint"], "key": "testing", "secret": "testing"})
    runner = CliRunner()
    out = runner.invoke(cli, ["catalogue", url, "--format", "csv", "--storage-options", options])
    assert out.exit_code == 0, out.output
    assert all(obs_id in out.output for obs_id in plan["obs_id"])
    png = tmp_path / "obs.png"
    out = runner.invoke(cli, ["show", url, plan["obs_id"].iloc[0], "--png", str(png), "--storage-options", options])
    assert out.exit_code == 0 and png.stat().st_size > 0, out.output
    # a fresh process without the endpoint in its environment: the flag alone finds the server
    env = {k: v for k, v in os.environ.items() if k != "AWS_ENDPOINT_URL"}
    done = subprocess.run([sys.executable, "-m", "rifs_xr.cli", "verify", url, "--storage-options", options],
                          capture_output=True, text=True, timeout=120, env=env)
    assert done.returncode == 0 and done.stdout.startswith("OK: 2 of 2"), done.stdout + done.stderr
    bad = runner.invoke(cli, ["verify", url, "--storage-options", "[1]"])
    assert bad.exit_code == 2 and "storage_options must be a JSON object" in bad.output


def _lock_body(loc) -> dict:
    return json.loads(loc.read_bytes(LOCK_FILE))


def _race_for_the_lock(loc) -> list:
    """Two threads call acquire_lock at once; what each got (a Lease or the StoreError)."""
    barrier = threading.Barrier(2)
    outcome: list = []

    def contender() -> None:
        barrier.wait()
        try:
            outcome.append(acquire_lock(loc, lease_s=30))
        except StoreError as exc:
            outcome.append(exc)

    threads = [threading.Thread(target=contender) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return outcome


def test_two_writers_exactly_one_takes_the_lock_object(s3):
    loc = locate(f"s3://{BUCKET}/two-writers.zarr")
    outcome = _race_for_the_lock(loc)
    leases = [o for o in outcome if isinstance(o, Lease)]
    refusals = [o for o in outcome if isinstance(o, StoreError)]
    assert len(leases) == 1 and len(refusals) == 1, outcome
    assert f"being written by pid {os.getpid()}" in str(refusals[0]) and "lease runs until" in str(refusals[0])
    assert _lock_body(loc)["token"] == leases[0].token
    # a survey on the held store is refused before anything is written
    galaxies, plan = demo_survey(1, sightlines=1, samples=["primary"], n_pixels=24, vlim_kms=200.0, delv_kms=20.0)
    with pytest.raises(StoreError, match="is being written by pid"):
        run_survey(plan, loc.url, galaxies=galaxies, client="synchronous", progress=False)
    assert loc.listdir("") == [LOCK_FILE]
    release_lock(loc, leases[0])
    assert not loc.exists(LOCK_FILE)
    assert run_survey(plan, loc.url, galaxies=galaxies, client="synchronous", progress=False).ok


def test_a_stale_lease_is_taken_over_by_exactly_one_and_a_live_one_is_not(s3):
    loc = locate(f"s3://{BUCKET}/stale.zarr")
    now = time.time()
    other = {"pid": 1, "host": "another-host", "start": "2026-01-01T00:00:00", "token": "theirs", "lease_s": 60}
    loc.put(LOCK_FILE, json.dumps({**other, "expires_unix": now + 600}).encode())
    with pytest.raises(StoreError, match="another-host"):  # another host's live lease: no pid to test, honoured
        acquire_lock(loc)
    assert _lock_body(loc)["token"] == "theirs"

    loc.put(LOCK_FILE, json.dumps({**other, "expires_unix": now - 1}).encode())  # its owner stopped renewing
    outcome = _race_for_the_lock(loc)
    leases = [o for o in outcome if isinstance(o, Lease)]
    assert len(leases) == 1, outcome  # the conditional overwrite (If-Match on the ETag read) lets one win
    assert _lock_body(loc)["token"] == leases[0].token
    release_lock(loc, leases[0])
    assert not loc.exists(LOCK_FILE)


def test_the_lease_is_renewed_and_a_lost_lease_stops_the_run(s3):
    loc = locate(f"s3://{BUCKET}/renewed.zarr")
    lease = acquire_lock(loc, lease_s=1.2)  # renewed every 0.3 s
    try:
        first = _lock_body(loc)["expires_unix"]
        time.sleep(1.5)
        body = _lock_body(loc)
        assert body["token"] == lease.token and body["expires_unix"] > first + 0.5  # renewed
        assert lease.lost is None
        lease.check()
    finally:
        release_lock(loc, lease)
    assert not loc.exists(LOCK_FILE)

    lease = acquire_lock(loc, lease_s=600)  # no renewal during this test
    try:
        loc.put(LOCK_FILE, json.dumps({"pid": 2, "host": "h2", "token": "intruder", "expires_unix": time.time() + 60})
                .encode())  # e.g. another run took over after this one's lease had expired
        assert not lease.refresh()
        with pytest.raises(StoreError, match=r"taken over by pid 2 on host h2"):
            lease.check()
    finally:
        release_lock(loc, lease)
    assert _lock_body(loc)["token"] == "intruder"  # not ours: left alone


def test_a_run_whose_lease_was_taken_over_stops(s3, monkeypatch):
    import rifs_xr.survey.run as run_mod

    url = f"s3://{BUCKET}/lost.zarr"
    galaxies, plan = demo_survey(2, sightlines=1, n_pixels=24, vlim_kms=200.0, delv_kms=20.0)  # 4 observations
    real = run_mod._observe_task
    seen: list[str] = []

    def task_then_intruder(row, store, options):
        out = real(row, store, options)
        seen.append(row["obs_id"])
        if len(seen) == 1:  # another run takes the lock over; this run's next renewal finds out
            loc = locate(url)
            loc.put(LOCK_FILE, json.dumps({"pid": 3, "host": "h3", "token": "x", "expires_unix": time.time() + 60})
                    .encode())
            time.sleep(0.8)
        return out

    monkeypatch.setattr(run_mod, "_observe_task", task_then_intruder)
    monkeypatch.setattr(run_mod, "acquire_lock", lambda path: acquire_lock(path, lease_s=1.2))
    with pytest.raises(StoreError, match="taken over by pid 3 on host h3"):
        run_survey(plan, url, galaxies=galaxies, client="synchronous", progress=False)
    assert len(seen) == 1  # stopped before the next observation


def test_a_spectral_survey_on_s3_exports_the_same_manga_files_as_on_disk(s3, tmp_path):
    from astropy.io import fits

    from rifs_xr.spectra import write_template
    from rifs_xr.survey import ObservingOptions, export_manga
    from rifs_xr.survey.options import TemplateFile
    from rifs_xr.synthetic import stellar_template

    template = write_template(stellar_template(), tmp_path / "t.fits")
    galaxies, plan = demo_survey(1, sightlines=1, samples=["primary"], n_pixels=24, vlim_kms=400.0, delv_kms=20.0)
    options = ObservingOptions(lsf="auto", noise=rifs_xr.PhotonNoise.manga(), template=TemplateFile(path=str(template)))
    url = f"s3://{BUCKET}/spectra.zarr"
    for store in (url, tmp_path / "local.zarr"):
        assert run_survey(plan, store, galaxies=galaxies, options=options, client="synchronous", progress=False).ok
    remote = export_manga(url, tmp_path / "from_s3", client="synchronous")  # the environment names the endpoint
    local = export_manga(tmp_path / "local.zarr", tmp_path / "from_disk", client="synchronous")
    assert remote.n_written == local.n_written == 1
    (obs_id, files), = remote.files.items()
    paths = list(files.values()) if isinstance(files, dict) else list(files)
    assert len(paths) >= 3  # LOGCUBE, LOGRSS, INTRINSIC
    for path in paths:
        twin = str(path).replace("from_s3", "from_disk")
        with fits.open(path) as a, fits.open(twin) as b:
            assert [h.name for h in a] == [h.name for h in b]
            for ha, hb in zip(a, b):
                if ha.data is not None and not isinstance(ha, fits.BinTableHDU):
                    np.testing.assert_array_equal(ha.data, hb.data)
    result = CliRunner().invoke(cli, ["export", url, "--manga", str(tmp_path / "cli"), "-q"])
    assert result.exit_code == 0, result.output
