"""Typed options: every controller's and estimator's, checked before anything is built.

The checks are the user's contract: an unknown key, a wrong type, a number outside the range
that bounds the work, a value not among the choices: one line naming the option, its value and
what is allowed, before the trim; a derived option follows its source.
"""

from __future__ import annotations

import json

import pytest

from controllers.nmpc_options import BLOCKS_20, NmpcOptions, blocks_for
from controllers.options import BlockingOptions, LmpcFdOptions, LmpcOptions, LqrOptions
from core.options import NoOptions, OptionError
from estimators.options import UkfOptions
from harness import registry
from harness.bridge import RunConfig, check_config, run


@pytest.mark.parametrize("cls, given, said", [
    (NmpcOptions, {"N": 1.5}, 'nmpc option "N" = 1.5; allowed: an integer 2..200'),
    (NmpcOptions, {"sqp_iters": 1_000_000}, 'option "sqp_iters" = 1000000; allowed: an '
     "integer 1..50"),
    (NmpcOptions, {"sqp_iter": 3}, 'unknown nmpc option "sqp_iter" (did you mean '
     '"sqp_iters"?); allowed: N, dt_s'),
    (NmpcOptions, {"solver": "osqp"}, "allowed: one of daqp, hpipm, ipopt"),
    (NmpcOptions, {"dt_s": 0}, "allowed: a number > 0 and <= 1 s"),
    (NmpcOptions, {"offset_free": 1}, "allowed: true or false"),
    (NmpcOptions, {"disturbances": ["q", "w"]}, 'option "disturbances" = [\'q\', \'w\']'),
    (NmpcOptions, {"blocks": [1, 2], "N": 4}, "positive integers summing to N = 4"),
    (NmpcOptions, {"fd_options": {"window": 2}}, "with limits = detected"),
    (NmpcOptions, {"scenarios": 9, "robust_horizon": 3}, "at most 81 leaves"),
    (LmpcFdOptions, {"fd": {"windw": 3}}, 'unknown lmpc-fd option "fd.windw" (did you mean '
     '"fd.window"?)'),
    (LmpcFdOptions, {"fd": {"window": 0}}, 'lmpc-fd option "fd.window" = 0; allowed: an '
     "integer 1..1000"),
    (LmpcOptions, {"N": 50}, "allowed: an integer 1..P (40)"),
    (LmpcOptions, {"fd": {}}, 'unknown lmpc option "fd"'),
    (LqrOptions, {"vt_fractions": [0.1]}, "a list of numbers 0.2..1"),
    (UkfOptions, {"initial_error": {"alpha": 3}}, "a state name with its unit"),
    (UkfOptions, {"initial_std": {"alpha": -1.0}}, "numbers >= 0"),
    (NoOptions, {"x": 1}, 'unknown this component option "x"; allowed: none'),
])
def test_a_bad_option_is_one_line_naming_it(cls, given, said):
    with pytest.raises(OptionError) as e:
        cls.from_dict(given)
    text = str(e.value)
    assert said in text and "\n" not in text, text


def test_json_shaped_values_become_the_field_types():
    o = NmpcOptions.from_dict({"blocks": [2, 2, 4, 12], "disturbances": ["q"],
                               "fd_options": {"window": 3}, "limits": "detected"})
    assert o.blocks == (2, 2, 4, 12) and o.disturbances == ("q",)
    assert o.fd_options.window == 3 and o.fd_options.threshold_deg == 1.0
    assert LmpcOptions.from_dict({"q": [1, 0, 0]}).q == (1.0, 0.0, 0.0)
    assert json.loads(json.dumps(o.to_dict()))["fd_options"]["window"] == 3
    assert NmpcOptions.of(o) is o and NmpcOptions.of(None) == NmpcOptions()


def test_the_horizon_alone_scales_the_input_blocks():
    """``--option N=30`` flies: the default blocks follow N (the benchmark's horizon sweep)."""
    assert NmpcOptions().blocks == BLOCKS_20 == blocks_for(20)
    for n in (2, 5, 8, 10, 13, 30, 40, 77, 200):
        b = NmpcOptions(N=n).blocks
        assert sum(b) == n and min(b) >= 1 and len(b) <= len(BLOCKS_20), (n, b)
    assert blocks_for(40) == (2, 2, 2, 4, 4, 6, 8, 12)  # BLOCKS_20 doubled
    assert NmpcOptions(N=8, blocks=(1,) * 8).blocks == (1,) * 8  # given ones are kept


def test_a_registry_entry_names_its_options_and_their_defaults():
    smpc = registry.options("controller", "smpc", {}, "f16-6dof")
    assert isinstance(smpc, NmpcOptions) and len(smpc.scenario_list) == 3
    fd = registry.options("controller", "smpc-fd", {"scenarios": 1}, "f16-6dof")
    assert fd.limits == "detected" and len(fd.scenario_list) == 1  # the user's over the entry's
    on_f16 = registry.options("controller", "lmpc", {}, "f16-6dof")
    on_pitch = registry.options("controller", "blocking", {"N": 8}, "pitch")
    assert (on_f16.P, on_f16.scheduled) == (80, True)  # the airframe's defaults
    assert isinstance(on_pitch, BlockingOptions) and (on_pitch.P, on_pitch.N) == (10, 8)
    with pytest.raises(OptionError, match='smpc option "N" = 0'):
        registry.options("controller", "smpc", {"N": 0}, "f16-6dof")


def test_every_component_describes_its_options_as_data():
    data = registry.describe()
    for kind in ("controller", "estimator"):
        for name, d in data[kind].items():
            for o in d["options"]:
                assert set(o) >= {"name", "type", "default", "unit", "help"}, (name, o)
                assert o["help"], (name, o["name"])
                if o["type"].startswith(("an integer", "a number")):
                    assert "range" in o or "choices" in o, (name, o["name"])
    nmpc = {o["name"]: o for o in data["controller"]["nmpc"]["options"]}
    assert nmpc["N"]["range"] == "2..200" and nmpc["solver"]["choices"] == ["daqp", "hpipm",
                                                                           "ipopt"]
    assert data["controller"]["smpc"]["defaults"] == {"scenarios": 3}
    json.dumps(data)  # plain data throughout


def test_options_are_refused_before_the_trim(tmp_path):
    cfg = RunConfig(controller="nmpc", controller_options={"sqp_iters": 10**6},
                    out=tmp_path / "never.mcap")
    with pytest.raises(ValueError, match="sqp_iters"):
        check_config(cfg)
    with pytest.raises(ValueError, match="sqp_iters"):
        run(cfg)
    assert not cfg.out.exists()
