"""Output folders: complete and verified or nothing (threeview.outputs), refused when non-empty
unless overwritten, one writer at a time, nothing left behind by a failure (disk full, a write
that fails silently, an exception)."""

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import small_reconstruction, with_default_sigint
from threeview import outputs, report
from threeview.errors import InvalidInputError, OutputError
from threeview.export import write_json, write_ply


def leftovers(parent: Path, name: str) -> list[Path]:
    """Temporary folders and lock files that a run into ``parent / name`` could leave."""
    return [p for p in parent.iterdir() if p.name.startswith(f".{name}.")]


def test_commit_writes_everything_with_a_manifest(tmp_path):
    target = tmp_path / "a" / "b" / "out"
    source = tmp_path / "input.bin"
    source.write_bytes(b"abc")
    with outputs.OutputFolder(target, command="test", inputs=[source], settings={"x": 1.5, "path": Path("p"), "bad": float("nan")}) as f:
        assert not target.exists() and (target.parent / ".out.lock").exists()
        write_json(f.path / "r.json", {"k": 1})
        (f.path / "sub").mkdir()
        write_ply(f.path / "sub" / "p.ply", np.eye(3))
        files = f.commit()
    assert target.is_dir() and not leftovers(target.parent, "out")
    (target.parent / "sibling").mkdir()
    assert target.stat().st_mode & 0o777 == (target.parent / "sibling").stat().st_mode & 0o777  # not mkdtemp's 0700
    manifest = json.loads((target / "manifest.json").read_text())
    assert [e["path"] for e in manifest["files"]] == ["r.json", "sub/p.ply"]
    for e in manifest["files"]:
        assert e["size"] == (target / e["path"]).stat().st_size and e["sha256"] == outputs.sha256(target / e["path"])
    assert manifest["inputs"][0]["sha256"] == outputs.sha256(source) and manifest["command"] == "test"
    assert manifest["settings"] == {"x": 1.5, "path": "p", "bad": "nan"}
    assert sorted(p.name for p in files) == ["manifest.json", "p.ply", "r.json"]


def test_a_failure_leaves_nothing_behind(tmp_path):
    target = tmp_path / "new" / "out"
    with pytest.raises(RuntimeError):
        with outputs.OutputFolder(target) as f:
            (f.path / "half.json").write_text("{")
            raise RuntimeError("the work failed")
    assert not (tmp_path / "new").exists()  # the parents it created go too


def test_the_leftovers_of_a_killed_run_are_removed_by_the_next(tmp_path):
    killed = tmp_path / ".out.threeview-abc123de.partial"
    killed.mkdir()
    (killed / "half.json").write_text("{")
    (tmp_path / ".out.v2.threeview-abc123de.partial").mkdir()  # another target's (out.v2): not touched
    with outputs.OutputFolder(tmp_path / "out") as f:
        assert not killed.exists()
        write_json(f.path / "a.json", {})
        f.commit()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".out.v2.threeview-abc123de.partial", "out"]


def test_a_non_empty_target_is_refused_and_overwrite_replaces_it_whole(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "old.ply").write_text("from an earlier run")
    with pytest.raises(InvalidInputError, match="not empty .*--overwrite"):
        outputs.OutputFolder(target).open()
    assert (target / "old.ply").exists() and not leftovers(tmp_path, "out")
    with outputs.OutputFolder(target, overwrite=True) as f:
        write_json(f.path / "new.json", {})
        f.commit()
    assert sorted(p.name for p in target.iterdir()) == ["manifest.json", "new.json"]
    assert not leftovers(tmp_path, "out")
    (tmp_path / "empty").mkdir()
    with outputs.OutputFolder(tmp_path / "empty") as f:  # an empty folder is no earlier result
        write_json(f.path / "a.json", {})
        f.commit()
    assert (tmp_path / "empty" / "a.json").exists()


def test_verification_catches_empty_cut_short_and_incomplete_files(tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    for name, content in (("a.json", b""), ("b.json", b'{"cut'), ("c.png", b"\x89PNG\r\n\x1a\n0000")):
        with outputs.OutputFolder(tmp_path / name) as f:
            (f.path / name).write_bytes(content)
            with pytest.raises(OutputError, match="nothing was written"):
                f.commit()
        assert not (tmp_path / name).exists() and not leftovers(tmp_path, name)
    with outputs.OutputFolder(tmp_path / "ply") as f:
        write_ply(f.path / "p.ply", np.eye(3))
        data = (f.path / "p.ply").read_bytes()
        (f.path / "p.ply").write_bytes(data[:-4])
        with pytest.raises(OutputError, match="p.ply is corrupt"):
            f.commit()
    # A COLMAP model that reads back with fewer points than were written (pycolmap's writers
    # do not report a failed write).
    model = pycolmap.Reconstruction()
    model.add_camera_with_trivial_rig(pycolmap.Camera(model="SIMPLE_PINHOLE", width=10, height=10, params=[5, 5, 5], camera_id=1))
    model.add_point3D(np.zeros(3), pycolmap.Track(), np.zeros(3, np.uint8))
    with outputs.OutputFolder(tmp_path / "colmap") as f:
        (f.path / "m").mkdir()
        pycolmap.Reconstruction().write_text(str(f.path / "m"))
        f.expect_colmap("m", model)
        with pytest.raises(OutputError, match="reads back incomplete"):
            f.commit()
    assert not (tmp_path / "colmap").exists()


def test_a_failed_fsync_in_any_of_the_sync_threads_fails_the_commit(tmp_path, monkeypatch):
    import errno
    import os

    real = os.fsync
    synced = []

    def fsync(fd):
        if os.readlink(f"/proc/self/fd/{fd}").endswith("k7.json"):
            raise OSError(errno.EIO, "I/O error")
        synced.append(fd)
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    with outputs.OutputFolder(tmp_path / "out") as f:
        for k in range(20):
            write_json(f.path / f"k{k}.json", {"k": k})
        with pytest.raises(OutputError, match="cannot write the outputs .*Input/output error"):
            f.commit()
    assert synced and not (tmp_path / "out").exists() and not leftovers(tmp_path, "out")


def test_a_png_cut_short_or_damaged_anywhere_is_refused(tmp_path):
    """PNGs are checked by their chunks' CRCs and IEND, not decoded: every cut and a flipped bit."""
    cv2 = pytest.importorskip("cv2")
    picture = np.random.default_rng(0).integers(0, 255, (40, 60, 3), np.uint8)
    png = cv2.imencode(".png", picture)[1].tobytes()
    flipped = bytearray(png)
    flipped[len(png) // 2] ^= 0x10
    for k, content in enumerate([png[:cut] for cut in range(1, len(png), 97)] + [png[:-1], bytes(flipped)]):
        with outputs.OutputFolder(tmp_path / f"bad{k}") as f:
            (f.path / "p.png").write_bytes(content)
            with pytest.raises(OutputError, match="p.png is corrupt"):
                f.commit()
    with outputs.OutputFolder(tmp_path / "good") as f:
        (f.path / "p.png").write_bytes(png)
        f.commit()
    assert (tmp_path / "good" / "p.png").read_bytes() == png


def test_a_silent_colmap_write_failure_is_caught(tmp_path, monkeypatch):
    """The disk-full case of pycolmap: it writes nothing (or empty files) and raises nothing."""
    from threeview import export

    real = export.write_colmap

    def silently_failing(model, folder, *, text=False):
        real(model, folder, text=text)
        for p in Path(folder).iterdir():
            p.write_bytes(b"")  # what a full disk left in the report
        return folder

    monkeypatch.setattr(report, "write_colmap", silently_failing)
    rec = small_reconstruction()
    with outputs.OutputFolder(tmp_path / "out") as f:
        report.write_outputs(rec, f.path, verify=f.expect_colmap)
        with pytest.raises(OutputError, match="colmap/initial"):
            f.commit()
    assert not (tmp_path / "out").exists() and not leftovers(tmp_path, "out")


def _cli(*args):
    return [sys.executable, "-m", "threeview.cli", *args]


SIMULATE = ("simulate", "--trials", "3", "--sigmas", "0.5", "--no-peers")


def test_two_runs_into_one_folder_at_once(tmp_path):
    """Two processes: the second finds the first's lock (or, if the first was already done, a
    non-empty folder) and stops with one line; the folder is the first's, complete."""
    target = tmp_path / "sim"
    first = subprocess.Popen(_cli(*SIMULATE, "--trials", "300", "-o", str(target)), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lock = tmp_path / ".sim.lock"
    deadline = time.time() + 60
    while not lock.exists() and first.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    second = subprocess.run(_cli(*SIMULATE, "-o", str(target)), capture_output=True, text=True, timeout=300)
    out, err = first.communicate(timeout=600)
    assert first.returncode == 0, err
    assert second.returncode == 2, second.stderr
    assert "another threeview run is writing" in second.stderr or "not empty" in second.stderr
    assert "Traceback" not in second.stderr
    manifest = json.loads((target / "manifest.json").read_text())
    assert manifest["settings"]["trials"] == 300
    for e in manifest["files"]:
        assert outputs.sha256(target / e["path"]) == e["sha256"]
    assert not leftovers(tmp_path, "sim")


def test_a_full_disk_leaves_nothing(tmp_path):
    """A 64 kB tmpfs (needs root to mount; the injected failures above run everywhere)."""
    disk = tmp_path / "full"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk)], capture_output=True, text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({mounted.stderr.strip()}); the injected write failures cover this")
    try:
        proc = subprocess.run(_cli(*SIMULATE, "-o", str(disk / "out")), capture_output=True, text=True, timeout=300)
        assert proc.returncode == 2, proc.stderr
        assert f"cannot write the outputs to {disk / 'out'}: No space left on device; nothing was written" in proc.stderr, proc.stderr
        assert "Traceback" not in proc.stderr
        assert list(disk.iterdir()) == []
    finally:
        subprocess.run(["umount", str(disk)], check=True)


def test_cli_refuses_a_used_folder_before_any_work(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "points.ply").write_text("old")
    start = time.perf_counter()
    proc = subprocess.run(_cli(*SIMULATE, "--trials", "100000", "-o", str(target)), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "not empty" in proc.stderr and "--overwrite" in proc.stderr
    assert time.perf_counter() - start < 30  # 100,000 trials would take minutes
    proc = subprocess.run(_cli(*SIMULATE, "-o", str(target), "--overwrite"), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert not (target / "points.ply").exists() and (target / "summary.md").exists()


def test_ctrl_c_leaves_nothing_and_says_so(tmp_path):
    """SIGINT during the work: the stage line says "interrupted" (not a time), then one line
    that nothing was written, and nothing is left."""
    import signal

    import cv2

    images = []  # textured enough that SIFT takes a while at full size; the run need not succeed
    for k in range(3):
        images.append(tmp_path / f"i{k}.png")
        noise = np.random.default_rng(k).integers(0, 255, (1200, 1600), dtype=np.uint8)
        cv2.imwrite(str(images[-1]), cv2.GaussianBlur(noise, (3, 3), 0))
    work = tmp_path / "work"
    work.mkdir()
    proc = subprocess.Popen(_cli("reconstruct", *map(str, images), "-o", str(work / "out"), "--max-size", "0"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=with_default_sigint)
    # Interrupt once the SIFT stage has started (its line is on stderr, without a newline until
    # it ends): a fixed delay raced the start-up on a loaded machine.
    chunks: list[str] = []
    reader = threading.Thread(target=lambda: chunks.extend(iter(lambda: proc.stderr.read(1), "")), daemon=True)
    reader.start()
    try:
        deadline = time.time() + 120
        while "features (SIFT) ..." not in "".join(chunks) and proc.poll() is None and time.time() < deadline:
            time.sleep(0.05)
        time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=120)
        reader.join(timeout=10)
    finally:
        proc.kill()
    err = "".join(chunks)
    assert proc.returncode == 130, err
    lines = err.rstrip().splitlines()
    assert lines[-1] == "threeview: interrupted; nothing was written" and lines[-2].endswith("... interrupted"), err
    assert "Traceback" not in err and list(work.iterdir()) == []
