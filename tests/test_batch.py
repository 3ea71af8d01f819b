"""`threeview batch` and the executor: manifests, per-job folders, resuming, typed failures, the
same results on a two-process LocalCluster as serially, a worker killed in the middle of a batch,
and the simulation through the executor. Small rendered triplets keep it fast."""

import json
import os
import signal
import threading
import time

import cv2
import numpy as np
import pytest

from threeview import _core, batch, cli, executor, simulation
from threeview.export import write_folder
from threeview.options import ReconstructOptions
from threeview.errors import InvalidInputError
from threeview.executor import Executor
from threeview.render import corner_scene

SETTINGS = batch.Settings(ReconstructOptions(n_features=1500, max_size=None))
SIZE = (400, 300)


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    """Two rendered triplets (different textures) and a blank one that has no features."""
    folder = tmp_path_factory.mktemp("triplets")
    names = {}
    for seed in range(2):
        scene = corner_scene(seed=seed, image_size=SIZE, focal_lengths=(350.0, 410.0, 470.0))
        names[f"t{seed}"] = []
        for k, img in enumerate(scene.images):
            cv2.imwrite(str(folder / f"t{seed}_{k}.png"), img)
            names[f"t{seed}"].append(f"t{seed}_{k}.png")
    blank = np.full((SIZE[1], SIZE[0], 3), 128, np.uint8)
    cv2.imwrite(str(folder / "blank.png"), blank)
    names["blank"] = ["blank.png"] * 3
    return folder, names


def manifest(folder, names, jobs, filename="jobs.csv"):
    path = folder / filename
    path.write_text("job,image0,image1,image2\n" + "".join(f"{j},{','.join(names[j])}\n" for j in jobs))
    return path


@pytest.fixture(scope="module")
def cluster():
    with Executor(workers=2, dashboard_address=None) as local:
        yield local


def comparable(out, job):
    """A job's reconstruction.json without its timings."""
    rec = json.loads((out / "jobs" / job / "reconstruction.json").read_text())
    rec.pop("stage_seconds")
    rec.get("refined", {}).pop("seconds", None)
    return rec


@pytest.fixture(scope="module")
def serial_run(images, tmp_path_factory):
    folder, names = images
    out = tmp_path_factory.mktemp("serial")
    jobs = batch.read_manifest(manifest(folder, names, ["t0", "t1", "blank"]))
    with Executor(workers=0) as serial:
        rows = batch.run_batch(jobs, out, SETTINGS, serial, progress=False)
    return out, rows


def test_manifest_rows_and_typed_errors(tmp_path):
    csv_path = tmp_path / "m.csv"
    csv_path.write_text("image0,image1,image2,focal_prior,cx,cy,mask\na.png,b.png,c.png,900 1000 1100,10,20,m.png\n\nd.png,e.png,f.png,,,,\n")
    jsonl = tmp_path / "m.jsonl"
    jsonl.write_text('{"images": ["a.png", "b.png", "c.png"], "focal_prior": [900, 1000, 1100], "principal_point": [10, 20], "mask": "m.png"}\n'
                     '{"image0": "d.png", "image1": "e.png", "image2": "f.png"}\n')
    jobs = batch.read_manifest(csv_path)
    assert jobs == batch.read_manifest(jsonl)
    assert [j.name for j in jobs] == ["job0001", "job0002"]
    assert jobs[0].images[0] == str(tmp_path / "a.png") and jobs[0].mask == str(tmp_path / "m.png")
    assert jobs[0].focal_prior == (900.0, 1000.0, 1100.0) and jobs[0].principal_point == (10.0, 20.0)
    assert jobs[1].focal_prior is None and jobs[1].principal_point is None and jobs[1].mask is None
    for text, words in (("image0,image1\na,b\n", "three image paths"),
                        ("job,image0,image1,image2\nx,a,b,c\nx,d,e,f\n", "repeats line 2"),
                        ("image0,image1,image2,known_focal\na,b,c,-5\n", "known_focal"),
                        ("image0,image1,image2,focal_prior,known_focal\na,b,c,5,5\n", "not both"),
                        ("image0,image1,image2,colour\na,b,c,red\n", "unknown field"),
                        ("job,image0,image1,image2\n../x,a,b,c\n", "job name"),
                        ("image0,image1,image2\n", "no jobs")):
        csv_path.write_text(text)
        with pytest.raises(InvalidInputError, match=words) as err:
            batch.read_manifest(csv_path)
        assert err.value.argument == "manifest"
    for text, words in (('[{"images": ["a", "b", "c"]}]', "not a JSON array"), ('{"images": ["a", "b"]}', "three image paths"),
                        ("{oops", "line 1: not JSON")):
        jsonl.write_text(text)
        with pytest.raises(InvalidInputError, match=words):
            batch.read_manifest(jsonl)


def test_serial_batch_writes_each_job_and_records_the_typed_failure(serial_run):
    out, rows = serial_run
    assert [r["job"] for r in rows] == ["t0", "t1", "blank"]
    assert [r["status"] for r in rows] == ["done", "done", "failed"]
    for r in rows[:2]:
        folder = out / "jobs" / r["job"]
        for name in ("reconstruction.json", "points.ply", "matches.png", "reconstruction.html", "colmap/refined/cameras.bin"):
            assert (folder / name).stat().st_size > 0, name
        assert len(r["focal_lengths"]) == 3 and r["refined"] and r["rms_px"] < 2
        assert r["camera_model"] == "SIMPLE_PINHOLE" and r["distortion"] is None  # the three-image default
        assert json.loads((folder / "job.json").read_text()) | {"skipped": False} == r
    assert rows[2]["error"] == "TooFewMatchesError" and "pair (0, 1)" in rows[2]["message"]
    assert json.loads((out / "jobs" / "blank" / "job.json").read_text())["error"] == "TooFewMatchesError"
    summary = json.loads((out / "summary.json").read_text())
    assert summary == rows
    csv_rows = (out / "summary.csv").read_text().splitlines()
    assert csv_rows[0].startswith("job,status,focal_lengths,camera_model,distortion") and len(csv_rows) == 4
    assert not list((out / "jobs").glob(".*"))


def test_rerun_skips_finished_jobs_and_retries_failed_ones_on_request(serial_run, images, tmp_path):
    folder, names = images
    out, _ = serial_run
    path = manifest(folder, names, ["t0", "t1", "blank"])
    written = {j: (out / "jobs" / j / "job.json").stat().st_mtime_ns for j in ("t0", "t1", "blank")}
    assert cli.main(["batch", str(path), "-o", str(out), "--workers", "0", "--features", "1500", "--max-size", "0"]) == 1
    rows = json.loads((out / "summary.json").read_text())
    assert all(r["skipped"] for r in rows)
    assert {j: (out / "jobs" / j / "job.json").stat().st_mtime_ns for j in written} == written
    assert cli.main(["batch", str(path), "-o", str(out), "--workers", "0", "--retry-failed", "--features", "1500", "--max-size", "0"]) == 1
    rows = json.loads((out / "summary.json").read_text())
    assert [r["skipped"] for r in rows] == [True, True, False] and rows[2]["error"] == "TooFewMatchesError"
    assert (out / "jobs" / "t0" / "job.json").stat().st_mtime_ns == written["t0"]
    assert (out / "jobs" / "blank" / "job.json").stat().st_mtime_ns != written["blank"]


def test_a_second_attempt_of_a_finished_job_writes_nothing(tmp_path):
    target = tmp_path / "jobs" / "a"
    assert write_folder(target, lambda tmp: (tmp / "job.json").write_text("first"), replace=False)
    assert not write_folder(target, lambda tmp: (tmp / "job.json").write_text("second"), replace=False)
    assert (target / "job.json").read_text() == "first"
    assert sorted(p.name for p in target.parent.iterdir()) == ["a"]


def test_cluster_of_two_processes_gives_the_serial_results(cluster, serial_run, images, tmp_path):
    folder, names = images
    out, serial_rows = serial_run
    assert cluster.workers == 2
    jobs = batch.read_manifest(manifest(folder, names, ["t0", "t1", "blank"]))
    rows = batch.run_batch(jobs, tmp_path, SETTINGS, cluster, progress=False)
    assert {r["worker"] for r in rows} != {serial_rows[0]["worker"]}  # ran in the worker processes
    for r, s in zip(rows, serial_rows):
        assert {k: v for k, v in r.items() if k not in ("seconds", "worker")} == {k: v for k, v in s.items() if k not in ("seconds", "worker")}
    for job in ("t0", "t1"):
        assert comparable(tmp_path, job) == comparable(out, job)


def test_simulation_through_a_scheduler_address_is_the_serial_one(cluster, monkeypatch):
    monkeypatch.setattr(simulation, "TRIALS_PER_TASK", 70)
    serial = simulation.run([0.5, 1.0], 200, peers=True, peer_trials=80, progress=False)
    with Executor(scheduler=cluster.cluster.scheduler_address) as remote:  # the scheduler-address mode
        assert remote.mode == "remote" and remote.workers == 2
        spread = simulation.run([0.5, 1.0], 200, peers=True, peer_trials=80, progress=False, executor=remote)
    whole = _core.paper_trials(simulation.SceneParams().as_dict(), 0.5, 200, 0, 0, 600.0)
    for a, b in zip(serial.levels, spread.levels):
        assert (a.failures, a.rms_f, a.rms_t, a.rms_r, a.peer_trials) == (b.failures, b.rms_f, b.rms_t, b.rms_r, b.peer_trials)
    focal = whole["focal"][:, 0, :]
    focal = focal[np.isfinite(focal)]
    assert serial.levels[0].rms_f["3view"] == float(np.sqrt(np.mean(focal ** 2)))  # the chunks are the unsplit trials
    assert serial.levels[0].failures["2view02"] == int(whole["failed"][:, 4].sum())


def test_a_worker_killed_mid_batch_loses_nothing_and_writes_nothing_twice(cluster, serial_run, images, tmp_path):
    folder, names = images
    serial_out, _ = serial_run
    client = cluster.client
    jobs = batch.read_manifest(manifest(folder, names, ["t0", "t1"], "kill.csv"))
    killed = {}

    def kill_the_first_busy_worker():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            busy = {w: keys for w, keys in client.processing().items() if keys}
            if busy:
                worker, keys = next(iter(busy.items()))
                pid = client.run(os.getpid, workers=[worker])[worker]
                os.kill(pid, signal.SIGKILL)
                killed.update(pid=pid, job=jobs[int(keys[0].rsplit("-", 1)[1])].name)
                return
            time.sleep(0.02)

    killer = threading.Thread(target=kill_the_first_busy_worker)
    killer.start()
    rows = batch.run_batch(jobs, tmp_path, SETTINGS, cluster, progress=False)
    killer.join()
    assert killed, "no worker was ever busy"
    assert [r["status"] for r in rows] == ["done"] * 2
    redone = next(r for r in rows if r["job"] == killed["job"])
    assert not redone["worker"].endswith(f":{killed['pid']}")  # finished by another worker process
    assert sorted(p.name for p in (tmp_path / "jobs").iterdir()) == sorted(j.name for j in jobs)  # no partial folder left
    for job in ("t0", "t1"):
        assert comparable(tmp_path, job) == comparable(serial_out, job)
    client.wait_for_workers(2, timeout=60)  # the nanny restarts the killed worker


def test_cli_batch_reports_and_bad_input_is_one_line(images, tmp_path, capsys, monkeypatch):
    folder, names = images
    bad = folder / "bad.csv"
    bad.write_text("image0,image1,image2,known_focal\na,b,c,zero\n")
    assert cli.main(["batch", str(bad), "-o", str(tmp_path), "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert "invalid manifest" in err and "line 2" in err and "Traceback" not in err
    assert cli.main(["batch", str(manifest(folder, names, ["blank"])), "-o", str(tmp_path), "--workers", "0"]) == 1
    assert "failed: blank: TooFewMatchesError" in capsys.readouterr().out
    monkeypatch.setattr(executor, "CONNECT_TIMEOUT_S", 1)
    with pytest.raises(InvalidInputError, match="cannot connect"):
        Executor(scheduler="tcp://127.0.0.1:9")


def _slow_square(x):
    time.sleep(0.05 * (x % 3))  # later tasks finish first
    if x == 4:
        raise ValueError("four")
    return x * x


def test_threads_in_this_process_give_the_serial_outcomes_in_order():
    with Executor(workers=0) as serial, Executor(workers=0, threads=3) as threaded:
        one = [(o.index, o.value, type(o.error)) for o in serial.map(_slow_square, range(8))]
        many = [(o.index, o.value, type(o.error)) for o in threaded.map(_slow_square, range(8))]
        assert threaded.describe() == "this process, 3 threads"
    assert many == one and one[4] == (4, None, ValueError) and one[7] == (7, 49, type(None))
    for bad in (0, -1, 1.5, True):
        with pytest.raises(InvalidInputError, match="threads"):
            Executor(workers=0, threads=bad)
