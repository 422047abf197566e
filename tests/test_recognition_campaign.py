"""End to end on a tiny campaign: `hman campaign`'s library → recordings → `hman recognise`.

The campaign (2 objects × 3 short trials, two worker processes) is recorded once per session.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from realtime import campaign
from realtime.cli import main
from realtime.cli.campaign_cmd import run_one
from recognition import report
from recognition.dataset import load_campaign, load_trial, trial_from_recording
from recognition.features import mp_features
from recognition.recording import RecordingError, load

pytestmark = pytest.mark.slow

OBJECTS = ("steel", "sponge")
TRIALS = 3
SHORT = {"indentation_s": 2.5, "sliding_s": 1.0}  # 2.5 s: room for Xu's loading stroke


@pytest.fixture(scope="session")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, campaign.CampaignSummary]:
    out = tmp_path_factory.mktemp("campaign")
    specs = campaign.plan(out, OBJECTS, TRIALS, seed=11, **SHORT)
    summary = campaign.run_campaign(specs, run_one, jobs=2)
    return out, summary


@pytest.fixture(scope="session")
def table(tiny: tuple[Path, campaign.CampaignSummary]) -> report.FeatureTable:
    """The feature table, built once (it writes the folder's feature cache for the CLI tests)."""
    return report.build_table(tiny[0], jobs=2)


def test_campaign_records_every_trial_reproducibly_named(tiny: tuple[Path, campaign.CampaignSummary]) -> None:
    out, summary = tiny
    assert summary.count("completed") == len(OBJECTS) * TRIALS, summary.lines()
    for obj in OBJECTS:
        for k in range(TRIALS):
            assert (out / obj / f"{obj}-t{k:02d}.mcap").is_file()
            assert campaign.recorded_status(out / obj / f"{obj}-t{k:02d}.mcap") == "completed"
    o = summary.outcomes[0]
    assert {"restitution", "stiffness", "viscosity", "friction"} <= set(o.estimates)
    assert o.spec.object in o.line(1, 6) and "completed" in o.line(1, 6)
    # seeds: from the campaign seed and the object, the same for every trial of an object
    assert len({s.seed for s in campaign.plan(out, OBJECTS, TRIALS, seed=11) if s.object == "steel"}) == 1
    assert campaign.trial_seed(11, "steel") != campaign.trial_seed(11, "sponge")
    assert campaign.trial_seed(11, "steel") != campaign.trial_seed(12, "steel")


def test_campaign_resumes_by_skipping_completed_trials(
    tiny: tuple[Path, campaign.CampaignSummary], capsys: pytest.CaptureFixture[str]
) -> None:
    out, _ = tiny
    argv = ["campaign", "--out", str(out), "--objects", ",".join(OBJECTS), "--trials", str(TRIALS)]
    argv += ["--indentation-s", "2.5", "--sliding-s", "1", "--seed", "11"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert f"0 recorded, {len(OBJECTS) * TRIALS} already there" in text


@pytest.mark.parametrize(
    ("change", "named"),
    [(["--indentation-s", "3.5"], "indentation_s 2.5"), (["--seed", "12"], "seed "), (["--sliding-s", "2"], "sliding_s 1.0")],
)
def test_a_campaign_resumed_with_other_settings_is_refused(
    tiny: tuple[Path, campaign.CampaignSummary], capsys: pytest.CaptureFixture[str], change: list[str], named: str
) -> None:
    """Resuming with other durations or seed kept the old trials silently: now refused, nothing run."""
    out, _ = tiny
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*.mcap")}
    opts = {"--indentation-s": "2.5", "--sliding-s": "1", "--seed": "11"}
    opts[change[0]] = change[1]
    argv = ["campaign", "--out", str(out), "--objects", ",".join(OBJECTS), "--trials", str(TRIALS)]
    argv += [x for kv in opts.items() for x in kv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "was recorded with" in err and named in err and "--no-resume" in err and "Traceback" not in err
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.mcap")} == before


def test_a_campaign_trial_is_what_hman_run_records(
    tiny: tuple[Path, campaign.CampaignSummary], tmp_path: Path
) -> None:
    out, _ = tiny
    spec = campaign.plan(out, OBJECTS, TRIALS, seed=11, **SHORT)[1]  # sponge t00
    meta = load(spec.path).trial
    assert meta["command"].split()[:2] == ["hman", "run"] and f"--seed {spec.seed}" in meta["command"]
    again = tmp_path / "again.mcap"
    argv = spec.run_argv()
    argv[argv.index("--record") + 1] = str(again)
    assert main(["run", *argv]) == 0
    a, b = load_trial(spec.path), load_trial(again)
    for col in ("f_n", "f_t", "x_n", "kappa", "mu"):
        np.testing.assert_array_equal(a.series[col], b.series[col])
    assert a.psi == b.psi


def test_dataset_rows_and_mp_equal_the_closing_estimates(tiny: tuple[Path, campaign.CampaignSummary]) -> None:
    out, _ = tiny
    ds = load_campaign(out, jobs=2)
    assert not ds.skipped and len(ds.trials) == len(OBJECTS) * TRIALS
    assert ds.objects == ["steel", "sponge"]  # hard first
    assert {ds.group_of("steel"), ds.group_of("sponge")} == {"hard", "soft"}
    assert sorted(r["trial"] for r in ds.table() if r["object"] == "steel") == list(range(TRIALS))
    for tr in ds.trials:
        mp = mp_features(tr)
        e = tr.estimates
        assert mp["psi"] == e["restitution"]
        assert mp["kappa"] == pytest.approx(e["stiffness"], rel=1e-12)
        assert mp["d"] == pytest.approx(e["viscosity"], rel=1e-12)
        assert mp["mu"] == pytest.approx(e["friction"], rel=1e-12)
        assert tr.rows("sliding", "slide").stop - tr.rows("sliding", "slide").start == pytest.approx(
            1000, abs=2
        )


def test_feature_table(table: report.FeatureTable) -> None:
    assert table.X.shape == (len(OBJECTS) * TRIALS, len(table.names)) and not table.skipped
    assert np.all(np.isfinite(table.X)), [
        n for n, ok in zip(table.names, np.isfinite(table.X).all(0), strict=True) if not ok
    ]
    assert table.classes == ["steel", "sponge"]


def test_hman_recognise_prints_the_table(
    tiny: tuple[Path, campaign.CampaignSummary],
    table: report.FeatureTable,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out, _ = tiny
    plots = tmp_path / "plots"
    assert main(["recognise", str(out), "--repeats", "3", "--gmm-repeats", "2", "--plot", str(plots)]) == 0
    captured = capsys.readouterr()
    text = captured.out
    # progress on stderr: the start and the end of the decoding, every file accounted for
    n = len(OBJECTS) * TRIALS
    done = [ln for ln in captured.err.splitlines() if ln.startswith("hman recognise: decoded ")]
    assert done[0].startswith("hman recognise: decoded 0/"), captured.err
    last = done[-1].split()[3]  # "k/total"
    k, total = (int(v) for v in last.split("/"))
    assert k == total and total + int(done[-1].split("(")[1].split()[0]) >= n, captured.err
    for name in ("MP", "SF", "CSSF", "EMP1", "EMP2"):
        assert any(line.startswith(name) for line in text.splitlines()), text
    assert "98.18 ± 0.42" in text and "MP subsets" in text and "χ² top 4" in text
    mp_line = next(line for line in text.splitlines() if line.startswith("MP "))
    assert "100.00 ± 0.00" in mp_line  # steel and sponge differ in every property
    assert (plots / "feature_sets.png").stat().st_size > 0
    assert (plots / "confusion_MP.png").is_file() and (plots / "mp_subsets.png").is_file()
    assert (out / report.CACHE_NAME).is_file()  # the second run reads the cache
    assert (
        main(["recognise", str(out), "--repeats", "2", "--gmm-repeats", "1", "--json", "--no-subsets"]) == 0
    )
    data = json.loads(capsys.readouterr().out)
    assert data["trials"] == len(OBJECTS) * TRIALS and set(data["sets"]) == {
        "MP",
        "SF",
        "CSSF",
        "EMP1",
        "EMP2",
    }
    assert data["sets"]["SF"]["n_features"] == 35 and len(data["sets"]["CSSF"]["features"]) == 4
    assert data["sets"]["MP"]["paper"]["accuracy_mean"] == 98.18


def test_bad_files_give_a_warning_naming_them_not_a_traceback(
    tiny: tuple[Path, campaign.CampaignSummary],
    table: report.FeatureTable,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out, _ = tiny
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    # the same relative paths and files (symlinks): the good ones come from the feature cache
    shutil.copy(out / report.CACHE_NAME, mixed / report.CACHE_NAME)
    for obj in OBJECTS:
        (mixed / obj).mkdir()
        for k in range(2):
            name = f"{obj}-t{k:02d}.mcap"
            os.symlink(out / obj / name, mixed / obj / name)
    good = (out / "steel" / "steel-t02.mcap").read_bytes()
    (mixed / "steel" / "steel-t02.mcap").write_bytes(good[: len(good) // 2])  # cut: no footer
    (mixed / "garbage.mcap").write_bytes(b"this is not a recording\n" * 10)
    (mixed / "empty.mcap").write_bytes(b"")
    code = main(["recognise", str(mixed), "--repeats", "2", "--gmm-repeats", "1", "--no-subsets"])
    captured = capsys.readouterr()
    assert code == 0
    assert "Traceback" not in captured.err
    for bad in ("steel-t02.mcap", "garbage.mcap", "empty.mcap"):
        assert any("skipping" in line and bad in line for line in captured.err.splitlines()), captured.err
    assert "recover" in captured.err  # the truncated one gets the hint
    assert "3 file(s) skipped" in captured.out
    bad_only = tmp_path / "bad"
    bad_only.mkdir()
    shutil.copy(mixed / "garbage.mcap", bad_only / "garbage.mcap")
    with pytest.warns(UserWarning, match=r"skipping .*garbage\.mcap: not an MCAP file"):
        ds = load_campaign(bad_only)
    assert not ds.trials and len(ds.skipped) == 1


def test_an_aborted_trial_is_kept_out(tiny: tuple[Path, campaign.CampaignSummary]) -> None:
    out, _ = tiny
    rec = load(out / "sponge" / "sponge-t01.mcap")
    aborted = dataclasses.replace(rec, status={"status": "aborted", "reason": "SafetyStop: too much force"})
    with pytest.raises(RecordingError, match=r"sponge-t01\.mcap: trial aborted \(SafetyStop"):
        trial_from_recording(aborted)
    assert math.isfinite(trial_from_recording(rec).psi)


def test_recognise_refuses_a_folder_without_enough_trials(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["recognise", str(tmp_path)]) == 2
    assert "need ≥ 2 objects" in capsys.readouterr().err
    assert main(["recognise", str(tmp_path / "missing")]) == 2


def test_recognise_out_writes_the_report_folder(
    tiny: tuple[Path, campaign.CampaignSummary],
    table: report.FeatureTable,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out, _ = tiny
    dest = tmp_path / "report"
    argv = ["recognise", str(out), "--repeats", "2", "--gmm-repeats", "1", "--no-subsets"]
    assert main([*argv, "--out", str(dest)]) == 0
    capsys.readouterr()
    md = (dest / "report.md").read_text()
    assert "**The objects are emulated.**" in md and "98.18 ± 0.42" in md  # the paper's beside ours
    assert "## Table III" in md and "## Table II" in md and "| MP | 4 | 6 | 100.00 ± 0.00 |" in md
    for png in ("confusion_MP.png", "feature_sets.png"):
        assert (dest / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"]({png})" in md
    # features.csv: one row per trial; MP columns equal each recording's closing estimates
    import csv

    rows = list(csv.DictReader((dest / "features.csv").open()))
    header = next(csv.reader((dest / "features.csv").open()))
    assert header[:4] == ["object", "group", "trial", "file"] and tuple(header[4:]) == table.names
    assert len(rows) == len(OBJECTS) * TRIALS
    for r in rows:
        e = load_trial(out / r["file"]).estimates
        assert (r["object"], r["group"]) in {("steel", "hard"), ("sponge", "soft")}
        assert float(r["kappa"]) == pytest.approx(e["stiffness"], rel=1e-12)
        assert float(r["psi"]) == e["restitution"]
    # results.json is what --json prints
    assert main([*argv, "--json"]) == 0
    assert json.loads((dest / "results.json").read_text()) == json.loads(capsys.readouterr().out)


def test_recognise_refuses_an_unwritable_report_folder_before_decoding(
    tiny: tuple[Path, campaign.CampaignSummary], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, _ = tiny
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert main(["recognise", str(out), "--no-cache", "--out", str(blocker / "report")]) == 2
    err = capsys.readouterr().err
    assert f"hman recognise: --out {blocker / 'report'}: cannot write the report there" in err
    assert "decoded" not in err and "Traceback" not in err  # refused before any analysis


def test_fit_then_predict_names_each_recordings_object(
    tiny: tuple[Path, campaign.CampaignSummary],
    table: report.FeatureTable,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out, _ = tiny
    path = tmp_path / "mp.json"
    assert main(["recognise", "fit", str(out), "-o", str(path)]) == 0
    assert f"on {len(OBJECTS) * TRIALS} trials of 2 objects" in capsys.readouterr().out
    saved = json.loads(path.read_text())
    assert saved["format"] == "hman-recognition-model" and saved["features"] == ["psi", "kappa", "d", "mu"]
    files = sorted(str(p) for p in out.rglob("*.mcap"))
    assert main(["recognise", "predict", str(path), *files, "--json"]) == 0
    preds = json.loads(capsys.readouterr().out)
    assert [Path(p["file"]).parent.name for p in preds] == [p["object"] for p in preds]
    for p in preds:
        assert p["posterior"] > 0.5 and p["runner_up"] == ({"steel", "sponge"} - {p["object"]}).pop()
    assert main(["recognise", "predict", str(path), files[0]]) == 0
    assert capsys.readouterr().out.startswith(f"{files[0]}: {Path(files[0]).parent.name} (posterior ")
    saved["version"] = 7
    path.write_text(json.dumps(saved))
    assert main(["recognise", "predict", str(path), files[0]]) == 2
    assert "model format version 7; this stack reads version 1" in capsys.readouterr().err
    assert main(["recognise", "fit", str(out), "-o", str(path), "--features", "kappa,hardness"]) == 2
    assert "--features: unknown feature set or feature hardness" in capsys.readouterr().err


def test_hman_run_model_ends_the_trial_with_the_prediction_recorded(
    tiny: tuple[Path, campaign.CampaignSummary],
    table: report.FeatureTable,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out, _ = tiny
    mp, sf = tmp_path / "mp.json", tmp_path / "sf.json"
    assert main(["recognise", "fit", str(out), "-o", str(mp)]) == 0
    assert main(["recognise", "fit", str(out), "-o", str(sf), "--features", "SF"]) == 0
    capsys.readouterr()
    spec = campaign.plan(out, OBJECTS, TRIALS, seed=11, **SHORT)[1]  # sponge t00
    argv = spec.run_argv()
    rec_path = tmp_path / "run.mcap"
    argv[argv.index("--record") + 1] = str(rec_path)
    # a model the run cannot evaluate is refused before the robot moves (no file)
    assert main(["run", *argv, "--model", str(sf)]) == 1
    assert "a run predicts from its estimates" in capsys.readouterr().err and not rec_path.exists()
    assert main(["run", *argv, "--model", str(mp)]) == 0
    printed = capsys.readouterr().out
    line = next(ln for ln in printed.splitlines() if ln.startswith("recognition: "))
    assert line.startswith("recognition: predicted sponge (posterior ") and "runner-up steel" in line
    events = [e for e in load(rec_path).events if e.get("action") == "recognition"]
    assert [e["what"] for e in events] == [line.removeprefix("recognition: ")]
    assert load_trial(rec_path).phases == load_trial(spec.path).phases  # not taken for a phase
