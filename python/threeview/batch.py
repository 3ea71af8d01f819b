"""``threeview batch``: many triplets from a manifest, each reconstructed like ``threeview
reconstruct`` into its own result folder, on an :class:`~threeview.executor.Executor`.

A manifest is a CSV file with a header, or JSON lines (``.jsonl``, ``.ndjson``, ``.json``), one
job per row: ``image0, image1, image2`` (paths, relative to the manifest's folder) and
optionally ``job`` (its name, default ``job0001``, ...), ``mask`` (a validity mask image),
``cx, cy`` (principal point, pixels), ``focal_prior`` and ``known_focal`` (one or three focal
lengths in pixels; in CSV separated by spaces). In JSON lines ``images`` may be a list of three
paths and ``principal_point`` a pair.

``OUT/jobs/JOB/`` holds a job's outputs and ``job.json`` (its row of the summary). The folder
appears in one rename once complete, so its presence means the job is finished: a rerun skips
it, and a second attempt of the same job (a worker presumed dead that was not) finds it and
writes nothing. ``OUT/summary.csv`` and ``OUT/summary.json`` list every job of the manifest.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import shutil
import socket
import sys
import time
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

from .errors import InvalidInputError
from .export import atomic_write_text, write_folder
from .options import ReconstructOptions

JOB_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
KNOWN_FIELDS = {"job", "image0", "image1", "image2", "images", "mask", "cx", "cy", "principal_point", "focal_prior", "known_focal"}
SUMMARY_FIELDS = ("job", "status", "focal_lengths", "camera_model", "distortion", "refined", "reliable", "reasons", "rms_px",
                  "points", "error", "message", "seconds", "worker")


@dataclass(frozen=True)
class Job:
    name: str
    images: tuple[str, str, str]  # absolute paths
    mask: str | None = None
    principal_point: tuple[float, float] | None = None
    focal_prior: tuple[float, ...] | None = None
    known_focal: tuple[float, ...] | None = None


@dataclass(frozen=True)
class Settings:
    """The options of ``reconstruct`` that apply to every job of a batch: ``options`` (whose
    principal point and focal lengths each job's own replace) and whether to bundle-adjust."""

    options: ReconstructOptions = ReconstructOptions()
    refine: bool = True


def read_manifest(path: Path) -> list[Job]:
    """The jobs of a manifest; a malformed row raises ``InvalidInputError`` naming its line."""
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"invalid manifest {path}: no such file", "manifest")
    base = path.resolve().parent
    rows = _json_lines(path) if path.suffix.lower() in (".jsonl", ".ndjson", ".json") else _csv_rows(path)
    jobs, seen = [], {}
    for line, row in rows:
        def bad(what: str):
            return InvalidInputError(f"invalid manifest {path} line {line}: {what}", "manifest")

        unknown = sorted(k for k in row if k not in KNOWN_FIELDS)
        if unknown:
            raise bad(f"unknown field(s) {', '.join(unknown)}; known: {', '.join(sorted(KNOWN_FIELDS))}")
        images = row.get("images")
        if images is None:
            images = [row.get(f"image{k}") for k in range(3)]
        if not isinstance(images, list) or len(images) != 3 or not all(isinstance(p, str) and p.strip() for p in images):
            raise bad("needs three image paths (image0, image1, image2)")
        name = str(row.get("job") or f"job{len(jobs) + 1:04d}")
        if not JOB_NAME.fullmatch(name):
            raise bad(f"job name {name!r} must be letters, digits, '.', '_' or '-', not starting with a punctuation mark")
        if name in seen:
            raise bad(f"job name {name!r} repeats line {seen[name]}")
        seen[name] = line
        pp = row.get("principal_point")
        if pp is None and (_given(row.get("cx")) or _given(row.get("cy"))):
            pp = [row.get("cx"), row.get("cy")]
        try:
            pp = None if not _given(pp) else _numbers(pp, "principal_point", (2,), positive=False)
            prior, known = (None if not _given(row.get(k)) else _numbers(row[k], k, (1, 3), positive=True)
                            for k in ("focal_prior", "known_focal"))
        except ValueError as exc:
            raise bad(str(exc)) from None
        if prior is not None and known is not None:
            raise bad("give either focal_prior or known_focal, not both")
        mask = str(base / row["mask"]) if _given(row.get("mask")) else None
        jobs.append(Job(name, tuple(str(base / p.strip()) for p in images), mask, pp, prior, known))  # type: ignore[arg-type]
    if not jobs:
        raise InvalidInputError(f"invalid manifest {path}: no jobs", "manifest")
    return jobs


def _csv_rows(path: Path):
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh, skipinitialspace=True)
        if reader.fieldnames is None:
            return []
        rows = []
        for row in reader:
            if None in row:
                raise InvalidInputError(f"invalid manifest {path} line {reader.line_num}: more values than columns", "manifest")
            if any(_given(v) for v in row.values()):
                rows.append((reader.line_num, {k.strip(): v.strip() for k, v in row.items() if k and v is not None}))
        return rows


def _json_lines(path: Path):
    rows = []
    if path.read_text().lstrip().startswith("["):
        raise InvalidInputError(f"invalid manifest {path}: expected JSON lines (one job object per line), not a JSON array", "manifest")
    for line, text in enumerate(path.read_text().splitlines(), 1):
        if not text.strip():
            continue
        try:
            row = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InvalidInputError(f"invalid manifest {path} line {line}: not JSON ({exc.msg})", "manifest") from None
        if not isinstance(row, dict):
            raise InvalidInputError(f"invalid manifest {path} line {line}: expected a JSON object", "manifest")
        rows.append((line, row))
    return rows


def _given(value) -> bool:
    return value is not None and value != "" and value != []


def _numbers(value, field: str, counts: tuple[int, ...], *, positive: bool) -> tuple[float, ...]:
    items = value.replace(";", " ").split() if isinstance(value, str) else (value if isinstance(value, list) else [value])
    try:
        numbers = tuple(float(v) for v in items)
    except (TypeError, ValueError):
        raise ValueError(f"{field} {value!r} is not a number or a list of numbers") from None
    if len(numbers) not in counts or not all(math.isfinite(v) and (v > 0 or not positive) for v in numbers):
        want = " or ".join(str(c) for c in counts)
        raise ValueError(f"{field} {value!r}: expected {want} finite{' positive' if positive else ''} number(s)")
    return numbers


def run_job(job: Job, settings: Settings, out: str) -> dict:
    """One job, on a worker: read the images, reconstruct and refine, write the outputs of
    ``reconstruct`` and ``job.json`` into the job's folder, all at once (``export.write_folder``;
    one that exists already is an earlier attempt's, finished first: then nothing is written).
    Every error is recorded in the returned row (its type and message), never raised; the row
    of the attempt that wrote the folder is returned."""
    start = time.perf_counter()
    target = Path(out) / "jobs" / job.name
    row = {"job": job.name, "worker": f"{socket.gethostname()}:{os.getpid()}"}
    try:
        rec, images = _reconstruct(job, settings)
        row.update(_result_fields(rec), status="done")
        fill = partial(_fill_outputs, rec, images, row, start)
        written = write_folder(target, fill, replace=False)
    except Exception as exc:  # recorded: one job's failure never stops the batch
        row = {"job": job.name, "worker": row["worker"], "status": "failed", "error": type(exc).__name__, "message": str(exc)}
        written = write_folder(target, partial(_fill_record, row, start), replace=False)
    if not written:
        return json.loads((target / "job.json").read_text())
    return row


def _reconstruct(job: Job, settings: Settings):
    from . import pipeline
    from .inputs import as_images, as_masks
    from .refine import RefineOptions

    images, names = as_images([Path(p) for p in job.images])
    masks = None if job.mask is None else as_masks(Path(job.mask), [(im.shape[1], im.shape[0]) for im in images])
    options = replace(settings.options, principal_point=job.principal_point, focal_prior=job.focal_prior, known_focal=job.known_focal)
    rec = pipeline.reconstruct(images, options, masks=masks, names=names)
    if settings.refine:
        rec = pipeline.refine(rec, RefineOptions(refine_focal_length=job.known_focal is None, shared_camera=options.same_camera))
    return rec, images


def _result_fields(rec) -> dict:
    from .lens import distortion_terms
    from .report import initial_models

    cameras = rec.refinement.cameras if rec.refinement is not None else rec.points.cameras
    models = rec.refinement.camera_models if rec.refinement is not None else initial_models(rec)
    # Each camera's distortion terms as "name=value" (none for a pinhole model).
    distortion = [", ".join(f"{n}={v:.6g}" for n, v in distortion_terms(m, p).items()) for m, p in models]
    reasons = list(rec.unreliable_reasons)
    if rec.refinement is not None:
        reasons += list(rec.refinement.warnings)
    return {"focal_lengths": [float(c.focal_length) for c in cameras], "camera_model": rec.camera_model,
            "distortion": distortion if any(distortion) else None, "refined": rec.refinement is not None,
            "reliable": bool(rec.initial_reliable), "reasons": reasons,
            "rms_px": None if rec.refinement is None else float(rec.refinement.final_rms_px),
            "points": int(rec.refinement.kept.sum() if rec.refinement is not None else rec.points.converged.sum())}


def _fill_outputs(rec, images, row: dict, start: float, folder: Path) -> None:
    from contextlib import nullcontext

    from .outputs import StagingFolder
    from .report import write_reconstruction

    staging = StagingFolder(folder)
    write_reconstruction(rec, images, staging, lambda _: nullcontext())
    staging.verify()
    _fill_record(row, start, folder)


def _fill_record(row: dict, start: float, folder: Path) -> None:
    row["seconds"] = round(time.perf_counter() - start, 3)
    (folder / "job.json").write_text(json.dumps(row, indent=2, allow_nan=False))


def _lost(job: Job, error: BaseException) -> dict:
    """The row of a job whose task ended without a record (its worker died too often)."""
    return {"job": job.name, "status": "failed", "error": type(error).__name__, "message": str(error)}


def _previous(target: Path) -> dict | None:
    try:
        return json.loads((target / "job.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _remove_partials(folder: Path) -> None:
    """Temporary folders of attempts that died (their job was re-run, or will be)."""
    for tmp in folder.glob(".*.partial"):
        shutil.rmtree(tmp, ignore_errors=True)


def run_batch(jobs: list[Job], out: Path, settings: Settings, executor, *, retry_failed: bool = False,
              progress: bool = True) -> list[dict]:
    """Every job not finished in ``out`` (and, with ``retry_failed``, those that failed) on the
    executor; writes the summary and returns its rows in manifest order, each with ``skipped``
    True when it was finished by an earlier run."""
    out = Path(out)
    folder = out / "jobs"
    folder.mkdir(parents=True, exist_ok=True)
    _remove_partials(folder)
    rows, todo = {}, []
    for job in jobs:
        record = _previous(folder / job.name)
        if record is not None and not (retry_failed and record.get("status") == "failed"):
            rows[job.name] = record | {"skipped": True}
            continue
        if record is not None or (folder / job.name).exists():
            shutil.rmtree(folder / job.name)
        todo.append(job)
    bar = _Progress(len(todo), executor, progress)
    try:
        for outcome in executor.map(partial(run_job, settings=settings, out=str(out)), todo, name="job"):
            job = todo[outcome.index]
            row = outcome.value if outcome.error is None else _lost(job, outcome.error)
            rows[job.name] = row | {"skipped": False}
            bar.update(row["status"] == "failed")
    finally:
        bar.close()
        _remove_partials(folder)
    ordered = [rows[job.name] for job in jobs if job.name in rows]
    write_summary(ordered, out)
    return ordered


def write_summary(rows: list[dict], out: Path) -> list[Path]:
    """``summary.json`` (the rows as they are) and ``summary.csv`` (lists joined by ' | '),
    each written under a temporary name and renamed."""
    out = Path(out)
    atomic_write_text(out / "summary.json", json.dumps(rows, indent=2, allow_nan=False))
    fields = SUMMARY_FIELDS + ("skipped",)

    def cell(value):
        if isinstance(value, list):
            return " | ".join(f"{v:.6g}" if isinstance(v, float) else str(v) for v in value)
        return "" if value is None else value

    text = io.StringIO()
    writer = csv.writer(text)
    writer.writerow(fields)
    for row in rows:
        writer.writerow([cell(row.get(k)) for k in fields])
    atomic_write_text(out / "summary.csv", text.getvalue())
    return [out / "summary.csv", out / "summary.json"]


class _Progress:
    """A bar of jobs done / failed / running."""

    def __init__(self, total: int, executor, enabled: bool):
        self.total, self.executor, self.done, self.failed = total, executor, 0, 0
        self.bar = None
        if enabled and total:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="job", file=sys.stderr)
            self.bar.set_postfix_str(f"done 0, failed 0, running {executor.running()}")

    def update(self, failed: bool) -> None:
        self.done += not failed
        self.failed += failed
        if self.bar is not None:
            self.bar.set_postfix_str(f"done {self.done}, failed {self.failed}, running {self.executor.running()}")
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
