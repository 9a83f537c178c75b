"""Damaged inputs (issue 9): the corpus through every entry point, configurable input limits, safe manifest paths, no pickle.

The corpus and the harness live in ``bench/damaged_corpus.py``; ``bench/damaged.py`` reports
the same counts as a table. Here every case goes through the library's develop and
ingest paths (in worker processes, so a crash or a hang is counted, not fatal), one
case of each category through the real command lines, and a folder of damaged and
good files through ``rawnerf-ingest``.
"""

from __future__ import annotations

import ast
import json
import os
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from bench import damaged_corpus as damaged
from rawnerf.cli.develop import main as develop_main
from rawnerf.cli.ingest import main as ingest_main
from rawnerf.dataset.format import load_dataset
from rawnerf.dataset.ingest import IngestConfig, ingest
from rawnerf.rawio import Limits, RawnerfError, read_exr, read_raw

REPO = Path(__file__).resolve().parents[1]

#: Fewest damaged files per category (the corpus is deterministic: these are floors, not guesses).
MINIMA = {
    "truncated-dng": 150, "truncated-arw": 4, "zeroed-pixels": 14, "bitflip-ifd": 100, "bitflip-pixels": 30, "removed-tag": 35,
    "garbage-tag": 100, "wrong-extension": 20, "empty": 15, "huge-dimensions": 12, "jpeg-xl": 5, "linear-raw": 5,
    "exr-nonfinite": 10, "exr-truncated": 40, "exr-bitflip": 30, "symlink": 8, "unreadable": 5,
}  # fmt: skip


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory, sony_arw: Path) -> damaged.Corpus:
    return damaged.build_corpus(tmp_path_factory.mktemp("damaged") / "corpus", arw=sony_arw)


def test_corpus_covers_every_category(corpus: damaged.Corpus) -> None:
    cases = corpus.damaged()
    assert len(cases) >= 500
    counts = Counter(c.category for c in cases)
    assert set(counts) == set(MINIMA)
    for category, minimum in MINIMA.items():
        assert counts[category] >= minimum, category
    expect = Counter(c.expect for c in cases)
    assert expect["error"] >= 400 and expect["success"] >= 40 and expect["either"] >= 200
    # Every case is one file-system entry of its own, with its own folder.
    assert len({c.path for c in corpus.cases}) == len({c.folder for c in corpus.cases}) == len(corpus.cases)
    # chmod 000 files where that blocks reads; where it does not (root), stand-ins, and a note saying so.
    n_chmod = sum("chmod 000" in c.detail for c in cases)
    assert n_chmod == 2 or (n_chmod == 0 and any("does not block reads" in note for note in corpus.notes))


def test_corpus_is_deterministic(corpus: damaged.Corpus, tmp_path: Path, sony_arw: Path) -> None:
    again = damaged.build_corpus(tmp_path / "again", arw=sony_arw)
    assert [(c.category, c.detail, c.expect) for c in again.cases] == [(c.category, c.detail, c.expect) for c in corpus.cases]
    assert again.digest == corpus.digest
    other = damaged.build_corpus(tmp_path / "other", seed=damaged.SEED + 1)
    assert other.digest != corpus.digest


def test_the_harness_counts_crashes_and_hangs_and_carries_on(corpus: damaged.Corpus, tmp_path: Path) -> None:
    control = corpus.cases[0].to_json()
    requests = [{"case": control, "entry": entry, "out": str(tmp_path / f"out-{k}")}
                for k, entry in enumerate(("selftest-crash", "develop", "selftest-hang", "develop"))]  # fmt: skip
    outcomes = damaged.run_requests(requests, tmp_path / "work", workers=1, timeout_s=3.0)
    assert [o["status"] for o in outcomes] == ["crash", "success", "hang", "success"]
    assert "signal 11" in outcomes[0]["message"] and "3 s" in outcomes[2]["message"]
    assert damaged.verdict_of(corpus.cases[0], outcomes[0]) == "crash"


def test_library_entry_points_over_the_whole_corpus(corpus: damaged.Corpus, tmp_path: Path) -> None:
    """Every case through develop and ingest: no crash, uncaught exception, hang or partial output; every error named."""
    results = damaged.run_cases(corpus.cases, tmp_path / "work", workers=2, timeout_s=60)
    table = damaged.summary_table((c.category, v) for c, _, v in results)
    print(f"\n{'category':16s} " + "  ".join(f"{v[:12]:>12s}" for v in damaged.VERDICTS[:6]))
    for category, counts in table.items():
        print(f"{category:16s} " + "  ".join(f"{counts[v]:12d}" for v in damaged.VERDICTS[:6]))
    failures = damaged.failures_of(results)
    assert not failures, f"{len(failures)} failures:\n" + "\n".join(failures[:40])
    assert damaged.worker_output(tmp_path / "work") == ""  # no library printed anything
    total = table["all"]
    for failure in damaged.FAILURES:
        assert total[failure] == 0, failure
    assert total[damaged.CLEAN_ERROR] + total[damaged.HARMLESS_SUCCESS] == 2 * len(corpus.cases)
    # Fatal damage is refused by both entry points, harmless damage goes through.
    n_error = sum(c.expect == "error" for c in corpus.cases)
    n_success = sum(c.expect == "success" for c in corpus.cases)
    assert total[damaged.CLEAN_ERROR] >= 2 * n_error and total[damaged.HARMLESS_SUCCESS] >= n_success
    for category in ("jpeg-xl", "linear-raw", "huge-dimensions", "empty", "exr-truncated", "unreadable"):
        assert table[category][damaged.HARMLESS_SUCCESS] == 0, category
    n_flips = sum(c.category == "bitflip-pixels" for c in corpus.cases)
    assert table["bitflip-pixels"][damaged.HARMLESS_SUCCESS] == 2 * n_flips


def test_command_lines_on_one_case_per_category(corpus: damaged.Corpus, tmp_path: Path) -> None:
    """The real rawnerf-develop and rawnerf-ingest: exit 1 with one 'error:' line naming the file, or a valid output."""
    sample = damaged.stratified(corpus.cases, 1)
    assert {c.category for c in sample} == set(corpus.categories())
    results = damaged.run_cli_cases(sample, tmp_path)
    bad = [f"#{c.index} {c.category} ({c.detail}) {prog}: {v}: rc={run['rc']} {run['stderr'][-300:]}"
           for c, prog, run, v in results if v not in (damaged.CLEAN_ERROR, damaged.HARMLESS_SUCCESS)]  # fmt: skip
    assert not bad, "\n".join(bad)
    verdicts = Counter(v for _, _, _, v in results)
    assert len(results) == 2 * len(sample) == 2 * 18
    assert verdicts[damaged.CLEAN_ERROR] >= 2 * sum(c.expect == "error" for c in sample) >= 2 * 13
    for _, _, run, v in results:
        assert (run["rc"] == 1) == (v == damaged.CLEAN_ERROR)


def test_folder_ingest_keeps_the_good_files_and_warns_once_per_damaged_one(corpus: damaged.Corpus, tmp_path: Path) -> None:
    cases = damaged.stratified(corpus.damaged(), 3)
    result = damaged.run_folder_ingest(corpus, cases, tmp_path, cli=True)
    assert result.status == "success", result.message
    assert result.good_kept and not result.stray_lines, result.stray_lines
    bad = {k: v for k, v in result.verdicts.items() if v not in (damaged.CLEAN_ERROR, damaged.HARMLESS_SUCCESS)}
    assert not bad
    assert len(result.verdicts) == len(cases) >= 45
    warned = Counter(name for name, _ in result.warnings)
    assert max(warned.values()) == 1 and len(result.warnings) >= 35


# ----- configurable limits ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def normal_files(corpus: damaged.Corpus) -> tuple[Path, Path]:
    """A normal 66x50 DNG (64x48 active) and a 32x24 EXR."""
    return corpus.root / "sources" / "source-a.dng", corpus.root / "sources" / "source-half-rgb.exr"


def test_lowered_limits_refuse_a_normal_file(normal_files: tuple[Path, Path]) -> None:
    dng, exr = normal_files
    assert read_raw(dng).shape == (48, 64)
    for limits, words in (
        (Limits(max_megapixels=0.003), ("66x50", "0.003 Mpix", "--max-megapixels", "raise the limit")),
        (Limits(max_side=60), ("66x50", "60 pixels per side", "--max-side")),
        (Limits(max_file_mb=4096 / (1 << 20)), (f"{dng.stat().st_size} bytes", "--max-file-mb")),
    ):
        with pytest.raises(RawnerfError) as info:
            read_raw(dng, limits=limits)
        assert info.value.path == str(dng)
        for w in words:
            assert w in info.value.reason, info.value.reason
    assert read_exr(exr)[0].shape == (24, 32, 3)
    with pytest.raises(RawnerfError, match="32x24.*--max-megapixels") as info:
        read_exr(exr, limits=Limits(max_megapixels=0.0007))
    assert info.value.path == str(exr)
    # Only a lowered limit says "raise the limit"; beyond any camera it is damage.
    with pytest.raises(RawnerfError, match="absurd for any camera"):
        Limits().check_dimensions("x.dng", 70_000, 10)
    with pytest.raises(RawnerfError, match="--max-megapixels must be positive"):
        Limits(max_megapixels=0)
    with pytest.raises(RawnerfError, match="--max-file-mb must be positive"):
        Limits(max_file_mb=float("nan"))


def test_limits_are_command_line_options(normal_files: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    dng, _ = normal_files
    out = tmp_path / "dev" / "out.png"
    with pytest.raises(SystemExit) as info:
        develop_main([str(dng), "-o", str(out), "--max-megapixels", "0.003"])
    assert info.value.code == 1
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(dng) in lines[0] and "--max-megapixels" in lines[0], lines
    assert not out.parent.exists() or not list(out.parent.iterdir())
    with pytest.raises(SystemExit) as info:
        develop_main([str(dng), "-o", str(out), "--max-side", "0"])
    assert info.value.code == 1 and "--max-side must be positive" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        develop_main([str(dng), "-o", str(out)])
    assert info.value.code == 0 and out.is_file()

    cap = tmp_path / "cap"
    cap.mkdir()
    (cap / "a.dng").write_bytes(dng.read_bytes())
    with pytest.raises(SystemExit) as info:
        ingest_main([str(cap), "-o", str(tmp_path / "ds"), "--max-file-mb", "0.001", "--workers", "1"])
    assert info.value.code == 1
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "a.dng" in lines[0] and "--max-file-mb" in lines[0], lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap", "dev"]
    with pytest.raises(RawnerfError, match="--max-side"):
        ingest(cap, tmp_path / "ds", IngestConfig(workers=1, limits=Limits(max_side=32)))


# ----- manifest paths -----------------------------------------------------------------------------------------


def _tiny_dataset(root: Path) -> dict:
    root.mkdir()
    np.save(root / "images.npy", np.zeros((1, 2, 3, 3), np.float16), allow_pickle=False)
    np.save(root / "saturated.npy", np.zeros((1, 2, 3), bool), allow_pickle=False)
    frame = {"name": "a", "source": "a.dng", "sha256": "", "split": "train", "exposure_time_s": 0.01, "iso": 100.0, "f_number": 2.8,
             "relative_exposure": 1.0, "exposure_group": 0, "cfa_pattern": "RGGB", "black_level": [[0.0, 0.0], [0.0, 0.0]],
             "white_level": 1.0, "mean_signal": 0.0, "saturated_fraction": 0.0, "problems": [], "develop": None, "metadata": {},
             "world_from_cam": None, "near_far": None}  # fmt: skip
    manifest = {"format": "rawnerf-dataset", "version": 1, "created_by": "test", "capture": "", "kind": "raw",
                "images_file": "images.npy", "saturated_file": "saturated.npy", "image_shape": [2, 3],
                "intrinsics": {"fx": 3.0, "fy": 3.0, "cx": 1.5, "cy": 1.0, "width": 3, "height": 2}, "rig": "forward-facing",
                "scene": {"parameterisation": "ndc", "near": 1.0, "far": 10.0}, "pose_source": "transforms", "pose_report": "",
                "holdout_every": 0, "dropped": [], "images": [frame], "timings": {},
                "exposure": {"reference_group": 0, "groups": [{"shutter_s": 0.01, "iso": 100.0, "f_number": 2.8}], "stops_spanned": 0.0}}  # fmt: skip
    (root / "manifest.json").write_text(json.dumps(manifest))
    return manifest


@pytest.mark.parametrize(
    "path, words",
    [
        ("../../etc/passwd", "escapes"),
        ("../outside.npy", "escapes"),
        ("sub/../../outside.npy", "escapes"),
        ("/etc/passwd", "absolute"),
        ("~/images.npy", "absolute"),
        ("link-out.npy", "escapes"),  # a link inside the dataset pointing out of it
        ("loop.npy", "unreadable array"),  # a link loop: refused, not a RuntimeError from pathlib
        (42, "not a file name"),
        ("", "not a file name"),
    ],
)
def test_manifest_paths_cannot_leave_the_dataset(tmp_path: Path, path: object, words: str) -> None:
    root = tmp_path / "ds"
    manifest = _tiny_dataset(root)
    np.save(tmp_path / "outside.npy", np.zeros((1, 2, 3, 3), np.float16), allow_pickle=False)
    os.symlink(tmp_path / "outside.npy", root / "link-out.npy")
    os.symlink("loop.npy", root / "loop.npy")
    assert load_dataset(root).images.shape == (1, 2, 3, 3)
    manifest["images_file"] = path
    (root / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(RawnerfError, match=words) as info:
        load_dataset(root)
    assert str(root) in str(info.value)


# ----- no pickle ----------------------------------------------------------------------------------------------


def _python_files() -> list[Path]:
    folders = ("rawio", "isp", "synth", "poses", "dataset", "nerf", "cli", "tests", "bench")
    return sorted(p for d in folders for p in (REPO / d).rglob("*.py")) + sorted(REPO.glob("*.py"))


def test_no_pickle_anywhere() -> None:
    """Every numpy load passes allow_pickle=False; nothing imports pickle or loads with a pickling library."""
    loads, offenders = 0, []
    for path in _python_files():
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import | ast.ImportFrom):
                names = [a.name for a in node.names] + ([node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
                if any(n.split(".")[0] in ("pickle", "cPickle", "dill", "cloudpickle", "joblib", "shelve") for n in names):
                    offenders.append(f"{path.name}:{node.lineno} imports a pickler")
            if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Attribute):
                continue
            owner = node.func.value
            if node.func.attr == "load" and isinstance(owner, ast.Name) and owner.id in ("np", "numpy", "jnp"):
                loads += 1
                flag = next((k.value for k in node.keywords if k.arg == "allow_pickle"), None)
                if not (isinstance(flag, ast.Constant) and flag.value is False):
                    offenders.append(f"{path.relative_to(REPO)}:{node.lineno} np.load without allow_pickle=False")
            if node.func.attr in ("load", "loads") and isinstance(owner, ast.Name) and owner.id in ("torch", "pickle"):
                offenders.append(f"{path.relative_to(REPO)}:{node.lineno} {owner.id}.{node.func.attr}")
    assert not offenders, offenders
    assert loads >= 8  # the dataset, checkpoint, pose and test loads were all seen
