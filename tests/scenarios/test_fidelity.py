import json

import numpy as np
import pytest

from aircraft import StateIndex, TrimCondition, thesis_model_for
from aircraft.linearise import linearise
from scenarios.cli import main
from scenarios.studies.fidelity import (
    StudyOptions,
    classify_modes,
    relative_difference,
    run_study,
    thesis_quirks,
)
from scenarios.studies.fidelity_report import render_markdown, write_report

NOMINAL = TrimCondition(900.0, 20000.0)
VALIDATION = TrimCondition(500.0, 10000.0)
#: Short runs: every section is computed, at a fraction of the default cost.
FAST = StudyOptions(duration_s=10.0, short_s=5.0, rates_hz=(120.0, 60.0), rate_repeats=1,
                    validity_amplitudes_deg=(0.1, 2.0))
PROVENANCE = {"git_commit": "test", "git_dirty": False, "python": "3.11", "packages": {}}


@pytest.fixture(scope="module")
def validation_study():
    return run_study(VALIDATION, FAST)


def perturbed(condition, row, col, factor=1.2, b_factor=1.0):
    model = thesis_model_for(condition)
    A = np.array(model.A)
    A[row, col] *= factor
    return model.with_matrices(A, np.array(model.B) * b_factor, name="perturbed")


def test_report_numbers_follow_a_perturbed_thesis_matrix(validation_study):
    base = validation_study
    changed = run_study(VALIDATION, FAST,
                        thesis=perturbed(VALIDATION, StateIndex.Q, StateIndex.ALPHA, 1.2, 1.1))
    thesis_a = np.array(changed.numbers["matrices"]["thesis"]["A"])
    assert thesis_a[StateIndex.Q, StateIndex.ALPHA] == pytest.approx(-1.836 * 1.2)
    # The relative difference is recomputed from the perturbed matrix.
    jsb = linearise(VALIDATION).A[StateIndex.Q, StateIndex.ALPHA]
    rel = changed.numbers["relative_difference"]["jsbsim-direct"]["A"]
    assert rel[StateIndex.Q][StateIndex.ALPHA] == pytest.approx((jsb + 1.836 * 1.2) / (1.836 * 1.2))
    # Modes, the LQR designed on it, and the closed-loop comparison all move.
    assert changed.numbers["eigenvalues"]["thesis"] != base.numbers["eigenvalues"]["thesis"]
    assert changed.numbers["lqr"]["K_x"] != base.numbers["lqr"]["K_x"]
    assert changed.numbers["rmse"]["lqr"][0]["q"] != base.numbers["rmse"]["lqr"][0]["q"]
    # A B no longer equal to the nominal one is no longer flagged as copied.
    ids = lambda study: {q["id"] for q in study.numbers["quirks"]}  # noqa: E731
    assert "copied-B" in ids(base) and "copied-B" not in ids(changed)
    md_base = render_markdown(base, "cmd", PROVENANCE)
    md_changed = render_markdown(changed, "cmd", PROVENANCE)
    sp = next(e for e in changed.numbers["modes"]["thesis"] if e["kind"] == "short period")
    assert f"{sp['wn_rad_s']:.4g}" in md_changed and f"{sp['wn_rad_s']:.4g}" not in md_base


def test_quirks_are_detected_from_the_numbers():
    nominal, validation = thesis_model_for(NOMINAL), thesis_model_for(VALIDATION)
    ids = {q["id"] for q in thesis_quirks(validation, [nominal])}
    assert {"h-row", "copied-B", "no-speed-coupling"} <= ids
    assert "h-row" not in {q["id"] for q in thesis_quirks(nominal, [validation])}
    corrected = thesis_model_for(VALIDATION, corrected=True)
    assert "h-row" not in {q["id"] for q in thesis_quirks(corrected, [nominal])}


def test_doublet_linearisation_is_valid_small_and_not_large():
    # Measured on the real JSBSim: a 0.1 deg doublet is reproduced by the linearisation, a
    # 2 deg one is not (the aerodynamic tables are piecewise linear near this trim).
    study_rows = run_study(NOMINAL, FAST).numbers["validity"]
    small, large = study_rows
    assert small["amplitude_deg"] == 0.1 and large["amplitude_deg"] == 2.0
    assert small["q"] < 0.05 and small["alpha"] < 0.05
    assert large["q"] > 0.2 and large["alpha"] > 0.2


def test_modes_are_classified():
    ev = np.array([-1.0 - 2.0j, -1.0 + 2.0j, 0.01 - 0.03j, 0.01 + 0.03j, 0.0, -13.0])
    kinds = {e["kind"]: e for e in classify_modes(ev)}
    assert set(kinds) == {"short period", "phugoid", "integrator", "short period (real)"}
    sp = kinds["short period"]
    assert sp["wn_rad_s"] == pytest.approx(5 ** 0.5)
    assert sp["zeta"] == pytest.approx(1 / 5 ** 0.5)
    assert sp["period_s"] == pytest.approx(np.pi)
    assert kinds["phugoid"]["stable"] is False


def test_relative_difference_marks_thesis_zeros():
    rel = relative_difference(np.array([2.0, 0.0]), np.array([3.0, 1.0]))
    assert rel[0] == 0.5 and np.isnan(rel[1])


def test_study_sections_and_rates(validation_study):
    n = validation_study.numbers
    assert set(n["trim"]) == {"direct", "fbw"}
    assert n["trim"]["direct"]["alpha_deg"] == pytest.approx(3.2497, abs=1e-3)  # FGTrim: 3.2514
    labels = set(validation_study.traces["lqr"])
    assert labels == {"lti-thesis", "lti-thesis (h-row corrected)", "lti-jsbsim", "jsbsim"}
    ref, other = n["rates"]
    assert ref["replay_rmse"]["full"]["h"] == 0.0
    assert other["replay_rmse"]["full"]["h"] > 0.0
    assert other["substeps"] == 12


def test_report_files_are_written(tmp_path, validation_study):
    transfer = {"path": "x.json", "rows": [{"policy": "qpf", "gap": 1.5}]}
    path = write_report(validation_study, tmp_path, "flightbench fidelity", transfer)
    text = path.read_text()
    for section in ("## 1. Trim", "## 2. Linear models", "## 3. Modes", "## 4. Time responses",
                    "## 5. Integration rate", "## 6. Policy transfer", "| qpf | 1.5 |"):
        assert section in text
    for figure in ("doublet.png", "lqr.png", "rates.png"):
        assert (tmp_path / figure).read_bytes()[:4] == b"\x89PNG"
        assert f"({figure})" in text
    payload = json.loads((tmp_path / "report.json").read_text())
    assert payload["eigenvalues"] == validation_study.numbers["eigenvalues"]
    assert not list(tmp_path.glob("*.tmp"))


def test_cli_at_a_non_thesis_condition(tmp_path, capsys):
    args = ["fidelity", "--vt", "700", "--h", "15000", "--out", str(tmp_path), "--duration",
            "10", "--rates", "120", "60", "--repeats", "1"]
    assert main(args) == 0
    text = (tmp_path / "vt700-h15000" / "report.md").read_text()
    assert "No thesis model" in text and "lti-jsbsim vs jsbsim" in text
    assert "lti-thesis vs" not in text
    assert "`flightbench fidelity --vt 700 --h 15000 --duration 10 " in text
    assert "Not produced by this command" in text
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--vt", "700"], "both --vt and --h"),
    (["--vt", "700", "--h", "15000", "--rates", "7"], "whole number"),
    (["--vt", "700", "--h", "15000", "--duration", "-1"], "duration_s=-1"),
    (["--transfer-results", "/nonexistent.json"], "transfer results"),
])
def test_cli_user_errors(tmp_path, capsys, args, message):
    assert main(["fidelity", "--out", str(tmp_path), *args]) == 2
    assert message in capsys.readouterr().err
