"""nnmpc-report: the full figure set of real short runs, figures skipped when they have nothing
to show, overlays labelled by what differs, titles, campaign distributions, and bad inputs
(exit status 2 naming the file, no traceback)."""

from __future__ import annotations

import json
import logging
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from nnmpc.report import CAMPAIGN_FIGURES, FIGURES, ReportInputError, main, write_report
from nnmpc.report import figures as F
from nnmpc.report.data import RunData, differences, load_run
from nnmpc.report.titles import label_runs, reconstructed_overrides, shorten, title_line
from nnmpc.runner import CONF_DIR, run

PNG = b"\x89PNG\r\n\x1a\n"


def _run(run_dir: Path, *overrides: str) -> Path:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=[*overrides, "progress=false", f"run_dir={run_dir}", "logger.enabled=false"])
    run(cfg)
    return run_dir


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("runs")
    return {
        "s0": _run(root / "s0", "scenario=reach", "scenario.duration=1.5"),
        "s2": _run(root / "sweep" / "0", "experiment=paper_fig15", "scenario.duration=2"),
        "s2_none": _run(root / "sweep" / "1", "experiment=paper_fig15", "scenario.duration=2", "adaptation=none"),
        "s3": _run(root / "s3", "experiment=paper_fig22", "scenario.duration=2"),
        "s4": _run(root / "s4", "experiment=paper_fig28", "scenario.duration=2", "scenario.mass_change.time=1.0"),
    }


def _stems(paths) -> set[str]:
    return {p.stem for p in paths}


def _check_pngs(paths) -> None:
    for p in paths:
        assert p.read_bytes()[:8] == PNG and p.stat().st_size > 5000, p


@pytest.mark.parametrize(("name", "skipped"), [
    ("s2", {"link_mass"}),
    ("s3", {"link_mass"}),
    ("s4", {"forecast_error"}),
    ("s0", {"forecast_error", "link_distances", "link_mass"}),
])
def test_each_scenario_gets_its_full_set_and_skips_only_empty_figures(runs, name, skipped, caplog):
    caplog.set_level(logging.INFO, logger="nnmpc.report")
    paths = write_report(runs[name])
    assert _stems(paths) == set(FIGURES) - skipped
    assert all(p.parent == runs[name] / "figures" for p in paths)
    _check_pngs(paths)
    notes = [r.getMessage() for r in caplog.records if r.getMessage().startswith("skipped")]
    assert {n.split()[1].rstrip(":") for n in notes} == skipped  # each skip is noted, with its reason
    if name == "s0":
        assert any("no moving objects" in n for n in notes) and any("no obstacles" in n for n in notes)


def test_titles_name_the_experiment_and_the_command_line(runs):
    """A run started from Python recorded no command line: it is reconstructed as the nearest
    experiment and what differs from it; the title is one line."""
    r = load_run(runs["s4"])
    title, settings = label_runs([r])
    assert title == "S4 mass_change"
    # logger.enabled=false and progress=false are no settings
    assert settings == ["experiment=paper_fig28", "scenario.duration=2", "scenario.mass_change.time=1"]
    fig = F.tracking_error([r], F.Context(title, settings))
    text = fig._suptitle.get_text()
    assert "\n" not in text and "S4 mass_change" in text and "experiment=paper_fig28" in text
    assert "scenario.mass_change.time=1" in text


def test_a_recorded_command_line_is_the_title_and_the_caption_has_it_whole(runs, tmp_path):
    d = tmp_path / "cli_run"
    shutil.copytree(runs["s0"], d)
    theta0 = "[0.01, 0.61, -1.21, 0.61]"
    (d / ".hydra").mkdir()
    (d / ".hydra" / "overrides.yaml").write_text(
        f"- scenario=reach\n- scenario.duration=1.5\n- run_dir={d}\n- progress=false\n- robot.theta0={theta0}\n")
    r = load_run(d)
    title, settings = label_runs([r])
    assert settings == ["scenario=reach", "scenario.duration=1.5", f"robot.theta0={theta0}"]
    line = title_line("tracking error", title, settings)
    assert line == ("tracking error — S0 reach · scenario=reach, scenario.duration=1.5, "
                    "robot.theta0=[0.01, 0.61, -1.21,…")
    paths = write_report(d)
    caption = (d / "figures" / "caption.txt").read_text()
    assert f"  robot.theta0={theta0}\n" in caption  # whole
    assert f"command line: scenario=reach scenario.duration=1.5 robot.theta0={theta0}\n" in caption
    assert "settings that differ from the project's defaults (scenario=reach):" in caption
    assert "scenario.duration=1.5" in caption.split("defaults (scenario=reach):")[1]
    assert all(p.name in caption for p in paths)


def test_title_line_shortens_values_and_counts_what_does_not_fit():
    assert shorten("robot.theta0=[0.0, 0.6, -1.2, 0.6, 0.1, 0.2, 0.3]", 10) == "robot.theta0=[0.0, 0.6…"
    assert shorten("seed=3", 10) == "seed=3" and shorten("no value here", 3) == "no value here"
    items = [f"key{i}=value{i}" for i in range(20)]
    line = title_line("xyz", "S1", items, chars=60)
    assert len(line) <= 60 and "\n" not in line
    shown = line.count("=value")
    assert 0 < shown < 20 and line.endswith(f" … +{20 - shown} in caption.txt")
    assert title_line("xyz", "S1", []) == "xyz — S1"


def test_a_reconstructed_command_line_names_an_interpolated_key_once(tmp_path):
    """plant.theta0 is ${robot.theta0}: a changed start posture is one override, not two."""
    from nnmpc.report.titles import _composed

    base, links = _composed(("scenario=reach",))
    assert links["plant.theta0"] == "robot.theta0"
    posture = [0.1, 0.5, -1.0, 0.5]
    flat = {**base, "robot.theta0": posture, "plant.theta0": posture, "seed": 7}
    assert reconstructed_overrides(flat, "reach") == [f"robot.theta0={posture}", "seed=7"]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfgs = [OmegaConf.to_container(compose("config", overrides=["scenario=reach", *o]), resolve=True)
                for o in ([], [f"robot.theta0={posture}"])]
    runs = [RunData(tmp_path / name, {"t": np.zeros(1)}, cfg) for name, cfg in zip("ab", cfgs, strict=True)]
    assert label_runs(runs) == ("S0 reach", [])  # the defaults: nothing shared to name
    assert [r.label for r in runs] == ["robot.theta0=[0.0, 0.6, -1.2, 0.6]", f"robot.theta0={posture}"]


def test_desired_path_is_drawn_above_the_end_effector_path(runs):
    r = load_run(runs["s3"])  # the target moves from the start (S2 holds a point for 10 s)
    fig = F.path3d([r], F.Context("S3"))
    ax = fig.axes[0]
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    assert not ax.computed_zorder  # drawing order follows zorder, not depth sorting
    assert lines["target path"].get_zorder() > lines["end effector"].get_zorder()
    assert lines["target path"].get_linestyle() == "--"
    texts = [t.get_text() for t in ax.texts]
    assert any(t.startswith("sphere r=0.1 m") for t in texts) and {"cube_a", "cube_c"} <= set(texts)
    held = F.path3d([load_run(runs["s2"])], F.Context("S2")).axes[0]  # 2 s of S2: a point, drawn as a marker
    assert [c.get_label() for c in held.collections if c.get_label() == "desired point"] == ["desired point"]


def test_s3_forecast_lines_are_named_and_the_target_drawn(runs):
    r = load_run(runs["s3"])
    fig = F.forecast_error([r], F.Context("S3"))
    assert [t.get_text() for t in fig.axes[0].get_legend().get_texts()] == ["sphere", "target"]
    fig = F.path3d([r], F.Context("S3"))
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "target path" in labels and any(lab.startswith(("caught at", "target, not caught")) for lab in labels)


def test_link_mass_marks_the_change(runs):
    r = load_run(runs["s4"])
    fig = F.link_mass([r], F.Context("S4"))
    ax = fig.axes[0]
    assert any("link4: 0.3 → 2.3 kg at t=1 s" in t.get_text() for t in ax.texts)
    assert any(ln.get_xdata()[0] == 1.0 for ln in ax.get_lines() if len(ln.get_xdata()) == 2)  # the marker


def test_overlay_of_two_runs_labels_what_differs(runs):
    paths = write_report([runs["s2"], runs["s2_none"]])
    assert all(p.parent == runs["s2"].parent / "figures" for p in paths)  # the sweep's directory
    assert _stems(paths) == set(FIGURES) - {"link_mass"}
    _check_pngs(paths)
    a, b = load_run(runs["s2"]), load_run(runs["s2_none"])
    title, settings = label_runs([a, b])
    assert (a.label, b.label) == ("adaptation=lyapunov", "adaptation=none")
    assert title == "S2 rectangle_dynamic" and "scenario.duration=2" in settings
    fig = F.xyz([a, b], F.Context(title, settings))
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["adaptation=lyapunov", "adaptation=none"]


def test_differences_collapse_a_group_choice_and_ignore_paths():
    flat = [{"adaptation.name": "lyapunov", "adaptation.lam": 0.9, "seed": 0, "run_dir": "/a", "logger.path": "x"},
            {"adaptation.name": "sgd", "adaptation.lr": 0.05, "seed": 1, "run_dir": "/b", "logger.path": "y"}]
    assert differences(flat) == [["adaptation=lyapunov", "seed=0"], ["adaptation=sgd", "seed=1"]]
    assert differences([{"a.b": 1.5}, {"a.b": 2.0}]) == [["a.b=1.5"], ["a.b=2"]]


def test_campaign_directory_gets_distributions(tmp_path, runs):
    camp = tmp_path / "campaign"
    camp.mkdir()
    shutil.copy(runs["s3"] / "config.yaml", camp / "config.yaml")
    rng = np.random.default_rng(0)
    b, n = 16, 40
    t = 0.5 * np.arange(n)
    dp = np.abs(rng.normal(0.01, 0.005, size=(b, n))) + np.exp(-t / 3)[None]
    np.savez(camp / "timeseries.npz", t=t, tracking_error=dp, clearance=0.05 + 0.1 * rng.random((b, n)),
             theta=np.zeros((b, n, 4)))
    robots = [{"tracking_rmse_m": float(np.sqrt(np.mean(dp[i] ** 2))), "min_clearance_m": 0.05 + 0.01 * i,
               "capture_time_s": None if i % 5 == 0 else 2.0 + i} for i in range(b)]
    (camp / "metrics.json").write_text(json.dumps({"job": "campaign", "robots": robots}))
    paths = write_report(camp)
    assert _stems(paths) == set(CAMPAIGN_FIGURES)
    assert all(p.parent == camp / "figures" for p in paths)
    _check_pngs(paths)
    fig = CAMPAIGN_FIGURES["campaign_metrics"]([load_run(camp)], F.Context("S3"))
    titles = [ax.get_title() for ax in fig.axes]
    assert titles == ["16 of 16 robots", "16 of 16 robots", "12 of 16 robots (4 undefined)"]
    (camp / "metrics.json").write_text(json.dumps({"job": "campaign", "robots": {"tracking_rmse_m": 1}}))
    with pytest.raises(ReportInputError, match="metrics.json.*list of per-robot"):
        write_report(camp)


@pytest.mark.parametrize(("file", "content", "why"), [
    ("timeseries.npz", b"PK\x03\x04 truncated", "not a readable timeseries archive"),
    ("config.yaml", b"scenario: [unclosed\n  name: x", "not valid YAML|not a readable config"),
    ("config.yaml", b"- just\n- a list\n", "expected a mapping"),
    ("metrics.json", b"{not json", "not readable JSON"),
])
def test_corrupt_input_names_the_file_and_exits_2(tmp_path, runs, capsys, file, content, why):
    d = tmp_path / "run"
    shutil.copytree(runs["s0"], d)
    (d / file).write_bytes(content)
    with pytest.raises(SystemExit) as exc:
        main([str(d)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert str(d / file) in err
    assert any(w in err for w in why.split("|")), err
    assert "Traceback" not in err


def test_cli_missing_directory_is_a_clean_error(tmp_path):
    exe = Path(sys.executable).parent / "nnmpc-report"
    proc = subprocess.run([str(exe), str(tmp_path / "nowhere")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "nowhere: not a directory" in proc.stderr and "Traceback" not in proc.stderr
