"""Controller files: a saved controller comes back identical, every kind of bad file is refused."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import fixed_genes

from gflqr_cas.artifacts import (
    SCHEMA_VERSION,
    TrainedController,
    load_controller,
    make_controller,
    save_controller,
)
from gflqr_cas.config import Config, SimConfig
from gflqr_cas.dynamics import System, build_system
from gflqr_cas.errors import ArtifactError
from gflqr_cas.fuzzy import TreeShape

SHAPE = TreeShape()


@pytest.fixture(scope="module")
def ctrl(system: System) -> TrainedController:
    return make_controller(
        system,
        SHAPE,
        fixed_genes(SHAPE),
        training={"generation": 7, "score": 0.93, "settings": {"islands": 4, "seed": 1}},
    )


@pytest.fixture
def saved(tmp_path: Path, ctrl: TrainedController) -> Path:
    return save_controller(ctrl, tmp_path / "ctrl.json")


# ---------------------------------------------------------------------------
# Round trip
# ---------------------------------------------------------------------------


def test_round_trip_restores_every_field(saved: Path, ctrl: TrainedController, system) -> None:
    back = load_controller(saved, system)
    assert back.shape == ctrl.shape
    assert np.array_equal(back.genes, ctrl.genes) and back.genes.dtype == np.int64
    assert back.params == ctrl.params
    assert back.config == ctrl.config
    assert back.model == ctrl.model
    assert back.training == ctrl.training
    assert np.array_equal(back.vector, ctrl.vector)


def test_round_trip_gives_identical_control_law_output(
    saved: Path, ctrl: TrainedController, system: System
) -> None:
    from gflqr_cas.controller import gflqr_steps

    back = load_controller(saved, system)
    steps = gflqr_steps(system, back.shape)
    xstar = np.radians([90.0, 45.0, 0.0, 0.0])
    plant = system.dyn.nominal_params
    mem = np.zeros(steps.n_mem)
    states = [
        np.radians([180.0, 0.0, 0.0, 0.0]),
        np.radians([120.0, 30.0, -40.0, 25.0]),
        np.array([0.3, 0.7, 0.1, -0.2]),
    ]
    for x in states:
        ours = steps.first(x, xstar, ctrl.vector, plant, mem)
        theirs = steps.first(x, xstar, back.vector, plant, mem)
        for name, a, b in zip(steps.first.name_out(), ours, theirs, strict=True):
            # Bit-identical, not merely close: the file keeps every parameter exactly.
            assert np.array_equal(np.asarray(a), np.asarray(b)), name


def test_save_is_atomic_and_creates_directories(tmp_path: Path, ctrl: TrainedController) -> None:
    out = save_controller(ctrl, tmp_path / "a" / "b" / "c.json")
    assert out.is_file()
    assert not any(p.suffix == ".tmp" for p in out.parent.iterdir())
    assert json.loads(out.read_text())["schema_version"] == SCHEMA_VERSION


# ---------------------------------------------------------------------------
# Bad files
# ---------------------------------------------------------------------------


def _edit(saved: Path, change: Callable[[dict[str, Any]], None]) -> Path:
    data = json.loads(saved.read_text())
    change(data)
    saved.write_text(json.dumps(data))
    return saved


def _set(*keys: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def change(data: dict[str, Any]) -> None:
        d = data
        for k in keys[:-1]:
            d = d[k]
        d[keys[-1]] = value

    return change


def _del(key: str) -> Callable[[dict[str, Any]], None]:
    def change(data: dict[str, Any]) -> None:
        del data[key]

    return change


def _genes(edit: Callable[[list[int]], None]) -> Callable[[dict[str, Any]], None]:
    def change(data: dict[str, Any]) -> None:
        edit(data["chromosome"])

    return change


def _first_gene(value: int) -> Callable[[list[int]], None]:
    def edit(genes: list[int]) -> None:
        genes[0] = value

    return edit


def _drop_last(genes: list[int]) -> None:
    genes.pop()


def _tweak_q_param(data: dict[str, Any]) -> None:
    # A hand-edited consequent that no longer matches its gene.
    data["params"]["q_consequents"][2][5] += 0.01


def _tweak_bounds(data: dict[str, Any]) -> None:
    data["params"]["log10_bounds"] = data["params"]["log10_bounds"][:-1]


BAD_FILES = {
    "wrong schema": (
        _set("schema", value="someone-else/controller"),
        "is not a gflqr-cas controller",
    ),
    "wrong version": (_set("schema_version", value=99), "schema version 99; this gflqr-cas reads"),
    "missing version": (_del("schema_version"), "schema version None"),
    "bad tree shape": (_set("tree_shape", "q_mfs", value=1), r"bad tree_shape: q_mfs must be >= 2"),
    "missing chromosome": (_del("chromosome"), "missing 'chromosome'"),
    "short chromosome": (
        _genes(_drop_last),
        r"chromosome has 221 genes; the tree shape needs 222",
    ),
    "gene out of range": (
        _genes(_first_gene(3)),
        r"bad chromosome: gene 0 \(bid1 consequent, rule 0\) = 3 is out of range; allowed "
        r"integers 0\.\.2",
    ),
    "negative gene": (_genes(_first_gene(-1)), r"gene 0 .* = -1 is out of range"),
    "params do not match": (_tweak_q_param, r"params\.q_consequents do not match the chromosome"),
    "params wrong shape": (_tweak_bounds, r"params\.log10_bounds has shape \(3, 2\)"),
    "params not numeric": (
        _set("params", "bid_consequents", value="abc"),
        r"params\.bid_consequents is not numeric",
    ),
    "bad settings": (
        _set("settings", "sim", "warp", value=9),
        r"bad settings: unknown setting 'warp'",
    ),
}


def test_not_json_is_refused(saved: Path) -> None:
    saved.write_text('{"schema": "gflqr-cas/controller", ')
    with pytest.raises(ArtifactError, match=r"ctrl\.json' is not valid JSON"):
        load_controller(saved)


def test_json_that_is_not_an_object_is_refused(saved: Path) -> None:
    saved.write_text("[1, 2, 3]")
    with pytest.raises(ArtifactError, match="is not a gflqr-cas controller"):
        load_controller(saved)


def test_missing_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match=r"nope\.json' does not exist"):
        load_controller(tmp_path / "nope.json")


@pytest.mark.parametrize("kind", sorted(BAD_FILES))
def test_bad_file_is_refused_with_its_own_message(saved: Path, kind: str) -> None:
    change, message = BAD_FILES[kind]
    _edit(saved, change)
    with pytest.raises(ArtifactError, match=message) as info:
        load_controller(saved)
    # Every message names the file, so the CLI can print it as is.
    assert str(saved) in str(info.value)


def test_messages_are_distinct() -> None:
    messages = [m for _c, m in BAD_FILES.values()]
    assert len(set(messages)) == len(messages)


def test_another_model_is_refused(saved: Path, system: System) -> None:
    _edit(saved, _set("model", "urdf_sha256", value="0" * 64))
    load_controller(saved)  # fine on its own: nothing to compare against
    with pytest.raises(ArtifactError, match=r"was trained for another model .*sha256 000000000000"):
        load_controller(saved, system)


def test_other_torque_limits_are_refused(saved: Path, system: System) -> None:
    _edit(saved, _set("model", "tau_max", value=[300.0, 150.0]))
    with pytest.raises(ArtifactError, match=r"trained with tau_max = \[300\.0, 150\.0\]"):
        load_controller(saved, system)


def test_other_gravity_is_refused(saved: Path, system: System) -> None:
    _edit(saved, _set("model", "gravity", value=[0.0, -9.81, 0.0]))
    with pytest.raises(ArtifactError, match=r"trained with gravity = \[0\.0, -9\.81, 0\.0\]"):
        load_controller(saved, system)


@pytest.mark.parametrize(
    ("section", "key", "value"),
    [("sim", "dt", 0.01), ("sim", "tol", 0.05), ("lqr", "r", 1e-3), ("lqr", "linearize", "state")],
)
def test_other_settings_are_refused(
    saved: Path, system: System, section: str, key: str, value: Any
) -> None:
    _edit(saved, _set("settings", section, key, value=value))
    load_controller(saved)  # a valid file, just not for this system
    with pytest.raises(ArtifactError, match=rf"was trained with \[{section}\] .*{key}={value!r}"):
        load_controller(saved, system)


def test_controller_for_other_settings_refused_by_a_system_built_from_them(
    tmp_path: Path, ctrl: TrainedController
) -> None:
    # The other direction: a system with other settings refuses our file.
    other = build_system(replace(Config(), sim=SimConfig(dt=0.02)))
    path = save_controller(ctrl, tmp_path / "c.json")
    with pytest.raises(ArtifactError, match=r"\[sim\] SimConfig\(dt=0\.0167"):
        load_controller(path, other)


# ---------------------------------------------------------------------------
# Portable metadata, hostile files, writes that never go through a link
# ---------------------------------------------------------------------------


def test_portable_metadata_strips_machine_paths() -> None:
    from gflqr_cas.artifacts import portable_metadata

    meta = {
        "polish": {"from": "/home/alice/runs/t1/best_controller.json", "seed": 0},
        "runs": ["C:\\Users\\bob\\run\\c.json", "~/x/y.json", "relative/z.json"],
        "note": "trained on a laptop",
        "share": "\\\\server\\share\\c.json",
    }
    out = portable_metadata(meta)
    assert out == {
        "polish": {"from": "best_controller.json", "seed": 0},
        "runs": ["c.json", "y.json", "relative/z.json"],
        "note": "trained on a laptop",
        "share": "c.json",
    }
    assert meta["polish"]["from"].startswith("/home")  # the input is not modified


def test_saved_controller_carries_no_machine_path(tmp_path: Path, ctrl: TrainedController) -> None:
    training = {**ctrl.training, "polish": {"from": str(tmp_path / "deep" / "c.json")}}
    out = save_controller(replace(ctrl, training=training), tmp_path / "p.json")
    text = out.read_text()
    assert str(tmp_path) not in text
    assert load_controller(out).training["polish"]["from"] == "c.json"


def test_save_refuses_links_and_devices(tmp_path: Path, ctrl: TrainedController) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_text("keep")
    link = tmp_path / "c.json"
    link.symlink_to(victim)
    with pytest.raises(ArtifactError, match="symbolic link"):
        save_controller(ctrl, link)
    with pytest.raises(ArtifactError, match="not a regular file"):
        save_controller(ctrl, "/dev/null")
    assert victim.read_text() == "keep"


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"\xff\xfe{}", "is not UTF-8 text"),
        (b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
        (b"{}" + b" " * (9 * 1024 * 1024), "more than the"),
    ],
    ids=["non-utf8", "deep", "huge"],
)
def test_hostile_files_are_artifact_errors(tmp_path: Path, content: bytes, message: str) -> None:
    p = tmp_path / "c.json"
    p.write_bytes(content)
    with pytest.raises(ArtifactError, match=message):
        load_controller(p)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["settings"]["lqr"].update(r=float("nan")), r"\[lqr\] r must be finite"),
        (lambda d: d["settings"]["sim"].update(tol="x"), r"\[sim\] tol must be a number"),
        (lambda d: d.update(chromosome=["1"] * 3), "chromosome must be a list of integers"),
        (lambda d: d.update(training=[1, 2]), "'training' must be an object"),
    ],
    ids=["r-nan", "tol-text", "genes-text", "training-list"],
)
def test_wrong_values_and_types_are_refused(saved: Path, edit: Callable, message: str) -> None:
    with pytest.raises(ArtifactError, match=message):
        load_controller(_edit(saved, edit))


def test_wrong_model_types_are_a_clean_refusal(saved: Path, system: System) -> None:
    path = _edit(saved, lambda d: d["model"].update(tau_max="abc"))
    with pytest.raises(ArtifactError, match="trained with tau_max = abc"):
        load_controller(path, system)
