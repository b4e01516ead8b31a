"""Settings: typed groups of at most ~15 fields, files in mm and deg converted to SI in one place."""

import dataclasses
import importlib
import json
import math
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import flexasm
from flexasm.errors import ConfigError
from flexasm.estimation.config import EstimatorConfig
from flexasm.experiments.scenario_file import load_preset, preset_names
from flexasm.settings import file_schema, from_file, to_file
from flexasm.skills.insert import InsertConfig

MAX_FIELDS = 15


def _settings_classes():
    """Every dataclass named *Config in flexasm, and the groups nested in the skill's and the estimator's."""
    found = set()
    for m in pkgutil.walk_packages(flexasm.__path__, "flexasm."):
        mod = importlib.import_module(m.name)
        found |= {v for k, v in vars(mod).items()
                  if isinstance(v, type) and dataclasses.is_dataclass(v) and k.endswith("Config")}
    todo = [InsertConfig, EstimatorConfig]
    while todo:
        cls = todo.pop()
        found.add(cls)
        todo += [type(getattr(cls(), f.name)) for f in dataclasses.fields(cls)
                 if dataclasses.is_dataclass(getattr(cls(), f.name))]
    return found


def test_no_settings_class_has_more_than_fifteen_fields():
    classes = _settings_classes()
    assert {InsertConfig, EstimatorConfig} <= classes and len(classes) > 15
    big = {c.__qualname__: len(dataclasses.fields(c)) for c in classes if len(dataclasses.fields(c)) > MAX_FIELDS}
    assert not big, big


@pytest.mark.parametrize("name", preset_names())
def test_every_preset_round_trips_through_its_file_form(name):
    """to_file writes mm and deg; from_file reads them back to the same SI values."""
    cfg = load_preset(name).config
    assert from_file(InsertConfig(strategy=cfg.strategy, estimator=cfg.estimator), to_file(cfg), "skill") == cfg
    assert from_file(EstimatorConfig(), to_file(cfg.estimator), "estimator") == cfg.estimator


def test_files_are_in_mm_and_deg_and_only_given_keys_change():
    base = InsertConfig()
    cfg = from_file(base, {"retry": {"retreat_mm": 20}, "path": {"d_R_max_deg": 3}}, "skill")
    assert cfg.retry.retreat == 20e-3 and math.isclose(cfg.path.d_R_max, math.radians(3.0))
    assert cfg.retry.retries == base.retry.retries and cfg.path.d_T_max == base.path.d_T_max
    assert to_file(cfg)["retry"]["retreat_mm"] == 20.0
    assert "retreat" not in to_file(cfg)["retry"] and "estimator" not in to_file(cfg)  # its own section


@pytest.mark.parametrize("section, problem", [
    ({"retry": {"retreat_mm": 0}}, r"skill\.retry\.retreat_mm=0\.0: .*> 0"),
    ({"retry": {"retreat_m": 0.01}}, r"skill\.retry\.retreat_m.*unknown \(known: .*retreat_mm"),
    ({"feel": {"lateral_mm": "two"}}, r"skill\.feel\.lateral_mm"),
    ({"strategy": "wiggle"}, r"skill\.strategy"),
    ({"control": {"oscillation": {"amplitude": [1, 2]}}}, r"oscillation\.amplitude"),
    ([1, 2], r"skill.*mapping"),
])
def test_a_bad_key_or_value_names_the_key_as_the_file_writes_it(section, problem):
    with pytest.raises(ConfigError, match=problem):
        from_file(InsertConfig(), section, "skill")


def test_schema_command_prints_the_scenario_file_schema():
    exe = Path(sys.executable).with_name("flexasm")
    r = subprocess.run([str(exe), "schema"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    schema = json.loads(r.stdout)
    assert {"skill", "estimator", "uncertainty", "true_offset"} <= set(schema["properties"])
    retry = schema["$defs"]["RetryFile"]["properties"]["retreat_mm"]
    assert retry["default"] == 15.0 and retry["description"] == "in mm"
    assert file_schema(EstimatorConfig)["properties"]["n"]["default"] == 1000
