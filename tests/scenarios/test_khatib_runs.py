"""Tabular runs with Khatib's field, on both trainers, through the band edge and back."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rich.console import Console

from scenarios import cli
from scenarios.config.schema import ScenarioError, validate
from scenarios.results import store
from scenarios.run.runner import run_scenarios

jsonschema = pytest.importorskip("jsonschema")

#: A field whose edge the runs cross: starts are drawn up to about 100 ft off the reference.
FIELD = {"form": "khatib", "k": 0.5e5, "h_safe": 60.0, "d0": 40.0}
SCENARIO = {
    "name": "khatib",
    "backends": ["lti-thesis"],
    "task": {"duration_s": 6.0},
    "safety": {"field": FIELD, "rpf_k": 0.1},
    "agents": [{"name": "q", "kind": "tabular", "params": {"k_qpf": 0.05},
                "safety": ["qpf", "rpf"]}],
    "protocol": {"episodes": 12, "greedy_every": 4, "greedy_last": 2, "decay_at": [6],
                 "train_seeds": [0], "eval_seeds": [100, 101], "checkpoint_every": 4},
    "log": {"telemetry": "eval"},
}


def quiet() -> Console:
    return Console(file=open("/dev/null", "w"), width=200)  # noqa: SIM115


def without_wall(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The scenario on the lock-step kernel (``auto``) and through the Gymnasium stack."""
    root = tmp_path_factory.mktemp("khatib")
    for trainer in ("auto", "gymnasium"):
        scenario = validate({**SCENARIO, "protocol": {**SCENARIO["protocol"],
                                                      "trainer": trainer}})
        status, _ = run_scenarios([scenario], root / trainer, 1, quiet())
        assert status == 0, trainer  # the runs used to fail on a -inf/NaN table
    return {trainer: {p.name.rsplit("__", 2)[-2]: p for p in (root / trainer).iterdir()
                      if p.is_dir()} for trainer in ("auto", "gymnasium")}


def test_khatib_runs_cross_the_edge_and_keep_a_finite_table_on_both_trainers(runs):
    """Regression: U = inf past the edge made QPF write -inf/NaN into Q, then
    ``argmin of an empty sequence`` in the greedy choice."""
    for safety in ("qpf", "rpf"):
        fast, slow = runs["auto"][safety], runs["gymnasium"][safety]
        rows = store.read_jsonl(fast / "episodes.jsonl")
        assert max(r["max_abs_h_err_ft"] for r in rows) > FIELD["h_safe"], safety
        for name in ("episodes.jsonl", "eval.jsonl"):
            assert without_wall(store.read_jsonl(fast / name)) == without_wall(
                store.read_jsonl(slow / name)), (safety, name)
            for row in store.read_jsonl(fast / name):
                assert math.isfinite(row["return"]) and math.isfinite(row["q_rmse_deg_s"])
        with np.load(fast / "agent.npz") as a, np.load(slow / "agent.npz") as b:
            assert np.all(np.isfinite(a["q"])) and np.any(a["q"] != 0.0), safety
            assert np.array_equal(a["q"], b["q"]), safety


def test_khatib_run_telemetry_validates_against_its_own_schemas(runs):
    """Every message of the evaluation telemetry validates against its channel's schema."""
    files = sorted(runs["gymnasium"]["qpf"].rglob("*.mcap"))
    assert files
    checked = 0
    for path in files:
        with open(path, "rb") as fh:
            for schema, _, message in make_reader(fh).iter_messages():
                jsonschema.validate(json.loads(message.data), json.loads(schema.data))
                checked += 1
    assert checked > 0


@pytest.mark.parametrize(("value", "expected"), [
    ("-1.0", "expected a finite value > 0"), ("0", "expected a finite value > 0"),
    (".inf", "expected a finite number"), ("abc", "expected a valid number"),
])
def test_a_bad_khatib_ceiling_is_refused_in_one_line(tmp_path, capsys, value, expected):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(SCENARIO))
    status = cli.main(["run", str(path), "--set", f"safety.field.u_max={value}",
                       "--results", str(tmp_path / "res")])
    err = capsys.readouterr().err.strip()
    assert status == 2 and len(err.splitlines()) == 1 and "Traceback" not in err
    for text in ("bad.yaml", "safety.field.u_max", expected):
        assert text in err, (text, err)
    assert not (tmp_path / "res").exists()


def strip_ceiling(value):
    """``value`` as written before the field had ``u_max``."""
    if isinstance(value, list):
        return [strip_ceiling(v) for v in value]
    if isinstance(value, dict):
        return {k: strip_ceiling(v) for k, v in value.items() if k != "u_max"}
    return value


@pytest.mark.parametrize("form", ["thesis", "khatib"])
def test_a_run_stored_before_the_ceiling_existed_counts_only_for_the_thesis_form(tmp_path, form):
    """The ceiling does not act on the thesis form: such a stored run is still the run asked
    for. A stored Khatib run had an infinite field, so it is another config."""
    field = {"form": form} if form == "thesis" else FIELD
    scenario = validate({**SCENARIO, "safety": {"field": field},
                         "agents": [{**SCENARIO["agents"][0], "safety": ["qpf"]}],
                         "protocol": {**SCENARIO["protocol"], "episodes": 2,
                                      "greedy_every": 0, "greedy_last": 1, "decay_at": []},
                         "log": {"telemetry": "none"}})
    assert run_scenarios([scenario], tmp_path, 1, quiet())[0] == 0
    (run,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    stored = json.loads((run / "config.json").read_text())
    assert stored["safety"]["field"]["u_max"] == pytest.approx(40.816, abs=1e-3)
    (run / "config.json").write_text(json.dumps(strip_ceiling(stored)))
    summary = json.loads((run / "summary.json").read_text())
    del summary["sha256"]  # the checksums of the config as first written
    (run / "summary.json").write_text(json.dumps(summary))
    stamp = (run / "summary.json").stat().st_mtime_ns
    if form == "thesis":
        assert run_scenarios([scenario], tmp_path, 1, quiet())[0] == 0
        assert (run / "summary.json").stat().st_mtime_ns == stamp  # complete: skipped
    else:
        with pytest.raises(ScenarioError, match="another config"):
            run_scenarios([scenario], tmp_path, 1, quiet())
