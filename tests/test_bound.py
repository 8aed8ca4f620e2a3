"""The specialist bound file (gflqr_cas.bound): written, read back, refused when malformed."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from gflqr_cas.bound import SpecialistBound, load_bound, save_bound, shipped_bound
from gflqr_cas.errors import ArtifactError


def _bound(n: int = 3) -> SpecialistBound:
    return SpecialistBound(
        tree="paper",
        baseline_key="abc123",
        labels=tuple(f"case{i}" for i in range(n)),
        ratios=np.linspace(0.8, 1.1, n),
        method="one specialist per case",
        command="python benchmarks/specialist.py --all",
    )


def test_round_trip_keeps_every_field_and_the_derived_figures(tmp_path) -> None:
    b = _bound()
    path = save_bound(b, tmp_path / "b.json")
    back = load_bound(path)
    assert back.labels == b.labels and back.tree == "paper" and back.baseline_key == "abc123"
    np.testing.assert_array_equal(back.ratios, b.ratios)
    data = json.loads(path.read_text())
    # The stored mean and count are what the ratios give (independently recomputed).
    assert data["mean"] == pytest.approx(np.mean([0.8, 0.95, 1.1]))
    assert data["below_one"] == 2 and back.below_one == 2


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(schema="gflqr-cas-controller"), "not a specialist bound file"),
        (lambda d: d.pop("baseline_key"), "'baseline_key' must be a non-empty string"),
        (lambda d: d.update(cases=[]), "'cases' must be a non-empty list"),
        (lambda d: d["cases"][1].update(ratio="0.9"), "case 1 needs a 'label' and a numeric"),
        (lambda d: d["cases"][0].update(ratio=True), "case 0 needs a 'label' and a numeric"),
        (lambda d: d["cases"][2].update(ratio=-1.0), "case 2 has ratio -1.0"),
        (lambda d: d["cases"][2].pop("label"), "case 2 needs a 'label'"),
    ],
)
def test_a_malformed_file_is_refused_by_name(tmp_path, edit, message) -> None:
    data = _bound().to_json()
    edit(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ArtifactError, match="bound file") as info:
        load_bound(path)
    assert message in str(info.value)


def test_nan_and_non_json_are_refused(tmp_path) -> None:
    good = json.dumps(_bound().to_json())
    text = good.replace('"ratio": 0.8}', '"ratio": NaN}')
    assert text != good
    (tmp_path / "nan.json").write_text(text)
    with pytest.raises(ArtifactError, match="case 0 has ratio nan"):
        load_bound(tmp_path / "nan.json")
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(ArtifactError, match="is not valid JSON"):
        load_bound(tmp_path / "junk.json")


def test_another_tree_baseline_or_case_list_is_refused() -> None:
    b = _bound()
    labels = list(b.labels)
    b.check_matches("paper", "abc123", labels, "B")
    with pytest.raises(ArtifactError, match="B bounds the 'paper' tree, not 'fine'"):
        b.check_matches("fine", "abc123", labels, "B")
    with pytest.raises(ArtifactError, match="baseline abc123, the controller's is zzz"):
        b.check_matches("paper", "zzz", labels, "B")
    with pytest.raises(ArtifactError, match="other cases"):
        b.check_matches("paper", "abc123", labels[::-1], "B")


def test_save_refuses_a_planted_link(tmp_path) -> None:
    target = tmp_path / "elsewhere.json"
    target.write_text("keep")
    os.symlink(target, tmp_path / "b.json")
    with pytest.raises(ArtifactError):
        save_bound(_bound(), tmp_path / "b.json")
    assert target.read_text() == "keep"


@pytest.mark.parametrize(
    ("tree", "controllers"),
    [
        ("paper", ("gflqr_planar2dof", "gflqr_planar2dof_default")),
        ("fine", ("gflqr_planar2dof_fine",)),
    ],
)
def test_a_shipped_bound_is_for_the_shipped_baseline_and_below_its_trees_scores(
    tree, controllers
) -> None:
    from pathlib import Path

    from gflqr_cas.baseline import shipped_baseline
    from gflqr_cas.scenarios import training_cases

    base = shipped_baseline()
    assert base is not None
    bound = shipped_bound(tree, base.key)
    assert bound is not None and bound.tree == tree
    assert list(bound.labels) == [c.label for c in training_cases()]
    assert shipped_bound(tree, "x") is None
    # No single controller of the tree can beat the per-case specialists on average:
    # the shipped ones' recorded scores (each checked against the engine in test_shipped).
    models = Path(__file__).resolve().parents[1] / "models"
    for name in controllers:
        summary = json.loads((models / f"{name}_training_summary.json").read_text())
        assert bound.mean < summary.get("shipped", summary)["score"], name


def test_the_deployment_bound_is_for_the_deployment_baseline() -> None:
    """The packaged bound under the hold rule with a one-sample delay belongs to the
    baseline of models/deployment.toml (the shipped deployment controller's), and the
    controller's recorded score is above it."""
    from pathlib import Path

    from gflqr_cas.baseline import compute_baseline
    from gflqr_cas.config import load_config
    from gflqr_cas.dynamics import build_system
    from gflqr_cas.scenarios import training_cases

    models = Path(__file__).resolve().parents[1] / "models"
    system = build_system(load_config(models / "deployment.toml"))
    cases = training_cases()
    base = compute_baseline(system, cases)  # the shipped table: no optimisation here
    bound = shipped_bound("paper", base.key)
    assert bound is not None and list(bound.labels) == [c.label for c in cases]
    assert "--config models/deployment.toml" in bound.command
    summary = json.loads(
        (models / "gflqr_planar2dof_hold_delay1_training_summary.json").read_text()
    )
    assert bound.mean < summary["shipped"]["score"]
