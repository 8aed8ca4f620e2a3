"""docs/conventions.md against the code: its defaults, its coverage, its sections.

The document writes a default as a code span ``key = value``: ``[section] key`` for a
TOML setting, ``Class.field`` for a settings dataclass, ``gflqr_cas.module.NAME`` for
a module constant. Each value is read as TOML and compared with the code's default,
so a default changed on one side only fails here. Every setting of the TOML tables
must be documented, and every ``§n`` cited anywhere in the repository must be a
section of the document.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import re
from pathlib import Path
from typing import Any

import pytest
import tomllib

from gflqr_cas import config
from gflqr_cas.baseline import BaselineSettings
from gflqr_cas.fuzzy import TreeShape
from gflqr_cas.genome import n_genes
from gflqr_cas.robustness import StudySettings
from gflqr_cas.training import GASettings

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "conventions.md"
TEXT = DOC.read_text(encoding="utf-8")

SECTIONS = {
    1: "Plant",
    2: "Simulation and cost",
    3: "Training cases",
    4: "LQR law",
    5: "The fuzzy tree",
    6: "Genetic algorithm",
    7: "Robustness",
    8: "Figures",
    9: "Deployment settings",
}

#: Settings dataclasses without a TOML table, by the name the document uses.
CLASSES: dict[str, type] = {
    "GASettings": GASettings,
    "TreeShape": TreeShape,
    "BaselineSettings": BaselineSettings,
    "StudySettings": StudySettings,
}

#: Settings of §9 that the closed-loop redesign adds to [sim]; checked once they exist.
PENDING = {
    ("sim", "delay_steps"),
    ("sim", "settling"),
    ("sim", "hold_time"),
    ("sim", "initial_torque"),
}

_QUOTED = re.compile(
    r"`(\[\w+\] \w+|(?:" + "|".join(CLASSES) + r")\.\w+|gflqr_cas(?:\.\w+)+) = ([^`]+)`"
)


def _quoted_defaults() -> list[tuple[str, str]]:
    """``(name, value text)`` of every ``key = value`` code span in the document."""
    return [(m.group(1), m.group(2).strip()) for m in _QUOTED.finditer(TEXT)]


def _toml_value(text: str) -> Any:
    return tomllib.loads(f"v = {text}")["v"]


def _plain(value: Any) -> Any:
    """Tuples as lists, recursively, to compare with TOML arrays."""
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return value


def _same(code: Any, doc: Any) -> bool:
    code, doc = _plain(code), _plain(doc)
    if isinstance(code, list) and isinstance(doc, list):
        return len(code) == len(doc) and all(_same(a, b) for a, b in zip(code, doc, strict=True))
    if isinstance(code, bool) or isinstance(doc, bool):
        return code is doc
    if isinstance(code, (int, float)) and isinstance(doc, (int, float)):
        return math.isclose(float(code), float(doc), rel_tol=1e-15, abs_tol=0.0)
    return bool(code == doc)


def _default(name: str) -> Any:
    """The code's default for a name as the document writes it."""
    m = re.fullmatch(r"\[(\w+)\] (\w+)", name)
    if m:
        section, key = m.groups()
        if section == "train":
            if key == "preset":
                from gflqr_cas.jobs.train import resolve_settings

                # The preset a run without one gets: the one whose settings it resolves to.
                got = resolve_settings(None, {}, None)
                from gflqr_cas.jobs.presets import PRESETS

                return next(
                    k
                    for k, v in PRESETS.items()
                    if all(getattr(got, f) == val for f, val in v.items())
                )
            return getattr(GASettings(), key)
        sub = getattr(config.Config(), section)
        if (section, key) in PENDING and not hasattr(sub, key):
            pytest.skip(f"[{section}] {key} lands with the closed-loop redesign")
        return getattr(sub, key)
    head, _, attr = name.rpartition(".")
    if head in CLASSES:
        return getattr(CLASSES[head](), attr)
    return getattr(importlib.import_module(head), attr)


QUOTED = _quoted_defaults()


def test_the_document_quotes_defaults() -> None:
    # The pattern matches the way defaults are written; a reformatted document
    # that it no longer matches must not pass silently.
    assert len(QUOTED) >= 50
    names = {n for n, _v in QUOTED}
    assert {"[sim] dt", "[lqr] r", "TreeShape.bound_grid", "StudySettings.spread"} <= names


@pytest.mark.parametrize(("name", "value"), QUOTED, ids=[n for n, _v in QUOTED])
def test_quoted_default_is_the_codes(name: str, value: str) -> None:
    doc = _toml_value(value)
    code = _default(name)
    assert _same(code, doc), f"docs/conventions.md says {name} = {value}, the code has {code!r}"


def _fields(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]


@pytest.mark.parametrize("section", ["plant", "sim", "lqr", "cases"])
def test_every_toml_setting_is_documented(section: str) -> None:
    cls = type(getattr(config.Config(), section))
    missing = [k for k in _fields(cls) if f"`[{section}] {k}" not in TEXT]
    assert not missing, f"[{section}] settings not in docs/conventions.md: {missing}"


def test_every_train_setting_and_settings_field_is_documented() -> None:
    missing = [
        k
        for k in _fields(GASettings)
        if f"`[train] {k}" not in TEXT and f"`GASettings.{k}" not in TEXT
    ]
    for name, cls in CLASSES.items():
        if name != "GASettings":
            missing += [f"{name}.{k}" for k in _fields(cls) if f"`{name}.{k}" not in TEXT]
    assert "`[train] preset" in TEXT
    assert not missing, f"settings not in docs/conventions.md: {missing}"


def _headings() -> dict[int, str]:
    return {
        int(m.group(1)): m.group(2).strip()
        for m in re.finditer(r"^## §(\d+) (.+)$", TEXT, flags=re.MULTILINE)
    }


def test_sections_are_numbered_as_the_project_cites_them() -> None:
    assert _headings() == SECTIONS


def _repo_files() -> list[Path]:
    skip = {".git", ".venv", "node_modules", "build", "dist"}
    out = []
    for ext in ("*.py", "*.md"):
        for p in ROOT.rglob(ext):
            rel = p.relative_to(ROOT)
            if not any(part in skip or part.endswith(".egg-info") for part in rel.parts):
                out.append(p)
    return sorted(out)


def test_every_section_citation_points_to_a_section() -> None:
    sections = set(_headings())
    bad = []
    files = _repo_files()
    assert any(p.name == "controller.py" for p in files)  # the walk found the sources
    for path in files:
        text = path.read_text(encoding="utf-8", errors="replace")
        for m in re.finditer(r"§\s*(\d+)", text):
            if int(m.group(1)) not in sections:
                line = text.count("\n", 0, m.start()) + 1
                bad.append(f"{path.relative_to(ROOT)}:{line}: {m.group(0)}")
    assert not bad, "citations of sections docs/conventions.md does not have:\n" + "\n".join(bad)


def test_the_document_states_the_derived_numbers() -> None:
    # Numbers the text derives from the defaults, recomputed from the code.
    from gflqr_cas.scenarios import training_cases

    shape = TreeShape()
    assert f"{n_genes(shape)} genes in all" in TEXT
    assert f"{len(training_cases())} cases" in TEXT
    assert f"({config.SimConfig().max_steps} for the defaults" in TEXT
    assert f"{BaselineSettings().budget:,}" in TEXT
    # The hold window of §9: ceil(hold_time / dt) samples, from the quoted defaults.
    quoted = dict(QUOTED)
    window = math.ceil(float(quoted["[sim] hold_time"]) / config.SimConfig().dt - 1e-9)
    assert f"({window} samples at the default `dt`)" in TEXT
    sl = shape.param_slices
    q_end = sl["q"].stop - 1
    assert f"| {sl['q'].start}–{q_end} | 4 × 49 = {shape.n_q_params} |" in TEXT
    assert f"| {sl['bounds'].start}–{sl['bounds'].stop - 1} | {shape.n_bound_params} |" in TEXT
