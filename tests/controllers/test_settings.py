"""One construction convention for every controller family: ``Family(structure, settings=None, **fields)``.

iP, MFPC and HEOL are built like NMPC and LinearMPC: from a frozen settings dataclass
(:class:`~mfpc_casadi.controllers.ip.IPSettings`, :class:`~mfpc_casadi.controllers.mfpc.MFPCSettings`,
:class:`~mfpc_casadi.controllers.heol.HEOLSettings`) with keyword overrides
(:func:`~mfpc_casadi.controllers.base.settings_from`). The runs built either way are compared bit
for bit, and the settings classes raise the errors (class and text) the constructors raised
when they took the same options as keywords.
"""

import dataclasses
import math
import pickle
import warnings

import numpy as np
import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.controllers import HEOLSettings, IPSettings, MFPCSettings

IP_LOOPS = [mc.IPLoop("h2", "u", alpha=5.0, gain=0.2, window=3.0)]
MFPC_LOOPS = [mc.MFPCLoop("h2", "u", alpha=5.0, horizon=5.0, window=3.0, q=1e-4)]
FLAT = mc.FlatSystem(plants.two_tanks(), ["h2"], alpha={"h2": 1.0})
RAMP = mc.flatness.setpoint_reference([(0.0, 3.0), (6.0, 3.4)], transition=6.0)

#: (family, its structure, its settings class, keyword settings that are not the defaults)
CASES = {
    "iP": (mc.IntelligentP, IP_LOOPS, IPSettings, dict(references={"h2": RAMP}, check_stability=False)),
    "MFPC play, shrinking": (mc.MFPC, MFPC_LOOPS, MFPCSettings,
                             dict(update="play", horizon_mode="shrinking", final_time=[12.0, 8.0])),
    "MFPC feedback": (mc.MFPC, MFPC_LOOPS, MFPCSettings, dict(update="feedback", alpha_true={"h2": 4.0},
                                                            references={"h2": 3.2})),
    "HEOL": (mc.HEOL, FLAT, HEOLSettings, dict(gain=0.1, window=2.0, transition=5.0, update="hold",
                                               startup="wait")),
}


def run(controller):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a short run's stability or sign warnings are not the point
        return mc.simulate(plants.two_tanks(), controller, plants.two_tanks_scenario(duration=15.0))


def assert_same_run(a, b):
    for name in ("t", "x", "u", "y_meas", "setpoints"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert sorted(a.signals) == sorted(b.signals)
    for name in a.signals:
        assert np.array_equal(a.signals[name], b.signals[name], equal_nan=True), name


@pytest.mark.parametrize("case", sorted(CASES))
def test_settings_and_keywords_build_the_same_controller(case):
    family, structure, cls, fields = CASES[case]
    by_keywords = family(structure, **fields)
    settings = cls(**fields)
    by_settings = family(structure, settings=settings)
    assert by_settings.settings is settings and by_keywords.settings == settings
    first, *rest = fields  # a settings object with a keyword override on top
    mixed = family(structure, settings=cls(**{k: fields[k] for k in rest}), **{first: fields[first]})
    assert mixed.settings == settings
    reference = run(by_keywords)
    assert not reference.outcome.failed
    assert_same_run(reference, run(by_settings))
    assert_same_run(reference, run(mixed))
    assert_same_run(reference, run(family(structure, settings=settings)))  # one settings object, many controllers


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_defaults_are_the_settings_defaults(case):
    family, structure, cls, _ = CASES[case]
    assert family(structure).settings == cls() == family(structure, settings=cls()).settings


def test_the_controllers_keep_the_attributes_other_code_reads():
    mfpc = mc.MFPC(MFPC_LOOPS, **CASES["MFPC play, shrinking"][3])
    assert (mfpc.update, mfpc.horizon_mode, mfpc.final_times) == ("play", "shrinking", (8.0, 12.0))
    assert mfpc.settings.final_time == (8.0, 12.0)  # sorted, as floats
    ip = mc.IntelligentP(IP_LOOPS, references={"h2": 3.0}, alpha_true={"h2": 4.0})
    assert ip.references["h2"].derivatives(1.0, 1)[:2] == [3.0, 0.0]  # the number as a constant reference
    assert ip.settings.references == {"h2": 3.0} and ip.alpha_true == {"h2": 4.0} and ip.check_stability
    heol = mc.HEOL(FLAT, **CASES["HEOL"][3])
    assert (heol.gains, heol.windows, heol.transition) == ({"h2": 0.1}, {"h2": 2.0}, {"h2": 5.0})
    # h2 has relative degree 2: the smoothness resolved from None
    assert (heol.update, heol.startup, heol.smoothness, heol.alpha_mode) == ("hold", "wait", 2, "reference")


def test_the_settings_are_copied_from_the_callers_mappings():
    refs = {"h2": 3.0}
    settings = IPSettings(references=refs)
    refs["h2"] = 4.0
    assert settings.references == {"h2": 3.0}


@pytest.mark.parametrize("case", sorted(CASES))
def test_an_unknown_field_is_named_with_the_valid_ones(case):
    family, structure, cls, _ = CASES[case]
    valid = ", ".join(f.name for f in dataclasses.fields(cls))
    with pytest.raises(mc.ControllerError) as err:
        family(structure, no_such_setting=1, references=None)  # a valid one beside it is not named
    assert str(err.value) == f"unknown {family.__name__} setting(s) ['no_such_setting']; valid settings: {valid}"


def test_a_renamed_field_is_named_with_its_new_name():
    with pytest.raises(mc.ControllerError, match=r"\['final_times'\] \(renamed: final_times -> final_time\)"):
        mc.MFPC(MFPC_LOOPS, horizon_mode="shrinking", final_times=[10.0])
    with pytest.raises(mc.ControllerError, match=r"\['mode'\] \(renamed: mode -> update\)"):  # the glossary's
        mc.MFPC(MFPC_LOOPS, mode="hold")
    with pytest.raises(mc.controllers.NMPCError, match=r"\(renamed: horizon -> n_horizon \(a count of control"):
        mc.NMPC(horizon=10)


@pytest.mark.parametrize("family,structure,wrong,expected", [
    (mc.IntelligentP, IP_LOOPS, MFPCSettings(), "IntelligentP settings must be a IPSettings, got MFPCSettings"),
    (mc.MFPC, MFPC_LOOPS, "play", "MFPC settings must be a MFPCSettings, got str 'play' (give the other settings "
                                  "by keyword, e.g. MFPC(update='play'))"),
    (mc.HEOL, FLAT, {"gain": 0.1}, "HEOL settings must be a HEOLSettings, got dict {'gain': 0.1}"),
])
def test_settings_of_another_type_are_an_error(family, structure, wrong, expected):
    with pytest.raises(mc.ControllerError) as err:
        family(structure, wrong)  # a second positional argument is the settings
    assert str(err.value).startswith(expected)


@pytest.mark.parametrize("cls", [IPSettings, MFPCSettings, HEOLSettings])
def test_the_settings_are_frozen_and_pickle(cls):
    settings = cls()
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.references = {"h2": 3.0}
    assert pickle.loads(pickle.dumps(settings)) == settings


#: The errors the constructors raised for these options when they took them as keywords (their text).
SAME_ERRORS = [
    (MFPCSettings, dict(update="sometimes"),
     "MFPC: unknown update 'sometimes'; use one of ('hold', 'play', 'feedback')"),
    (MFPCSettings, dict(horizon_mode="fixed"),
     "unknown horizon mode 'fixed'; use one of ('receding', 'shrinking')"),
    (MFPCSettings, dict(horizon_mode="shrinking"), "horizon_mode='shrinking' needs final_time"),
    (MFPCSettings, dict(final_time=10.0), "final_time is only used with horizon_mode='shrinking'"),
    (MFPCSettings, dict(horizon_mode="shrinking", final_time=[10.0, math.inf]),
     "final_time must be finite, got [10.0, inf]"),
    (MFPCSettings, dict(references={"h2": "3"}), "MFPC reference of 'h2' must be a Reference (an object with "
                                                  "derivatives(t, order) and smoothness, e.g. setpoint_reference(...)) "
                                                  "or a number, got '3'"),
    (IPSettings, dict(references={"h2": math.nan}), "iP reference of 'h2' must be finite, got nan"),
    (HEOLSettings, dict(startup="hold"), "HEOL: unknown startup 'hold'; use one of ('wait', 'steady')"),
    (HEOLSettings, dict(update="deviation"), "HEOL: unknown update 'deviation'; use one of ('play', 'hold')"),
    (HEOLSettings, dict(alpha="sometimes"),
     "unknown alpha mode 'sometimes'; use 'reference', 'initial' or numbers"),
    (HEOLSettings, dict(references={"h2": None}), "HEOL reference of 'h2' must be a Reference (an object with "
                                                   "derivatives(t, order) and smoothness, e.g. setpoint_reference(...)) "
                                                   "or a number, got None"),
]
FAMILY = {IPSettings: (mc.IntelligentP, IP_LOOPS), MFPCSettings: (mc.MFPC, MFPC_LOOPS), HEOLSettings: (mc.HEOL, FLAT)}


@pytest.mark.parametrize("cls,fields,message", SAME_ERRORS, ids=[m[:40] for _, _, m in SAME_ERRORS])
def test_the_settings_raise_the_constructors_errors(cls, fields, message):
    family, structure = FAMILY[cls]
    for build in (lambda: cls(**fields), lambda: family(structure, **fields)):
        with pytest.raises(mc.ControllerError) as err:
            build()
        assert str(err.value) == message


@pytest.mark.parametrize("cls,fields,message", [
    (IPSettings, dict(check_stability="yes"), "iP check_stability must be True or False, got 'yes'"),
    (MFPCSettings, dict(alpha_true={"h2": 0.0}),
     "MFPC alpha_true of 'h2': alpha must be finite and non-zero, got 0.0"),
    (MFPCSettings, dict(references=[("h2", 3.0)]), "MFPC references must be a mapping {output: Reference} or None, "
                                                   "got list [('h2', 3.0)]"),
    (HEOLSettings, dict(guess=[1.0]), "HEOL guess must be a mapping {state or input: value} or None, got list [1.0]"),
])
def test_the_new_checks_name_the_bad_value(cls, fields, message):
    with pytest.raises(mc.ControllerError) as err:
        cls(**fields)
    assert str(err.value) == message


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_repr_shows_the_settings_that_differ_from_the_defaults(case):
    family, structure, cls, fields = CASES[case]
    text = repr(family(structure, **fields))
    for name in fields:
        assert f"{name}=" in text
    assert "check_stability" not in repr(family(structure))
    if family is not mc.HEOL:  # the keywords rebuild the controller
        names = {"MFPC": mc.MFPC, "IntelligentP": mc.IntelligentP, "MFPCLoop": mc.MFPCLoop, "IPLoop": mc.IPLoop,
                 "inf": math.inf, **{type(r).__name__: type(r) for r in (fields.get("references") or {}).values()}}
        rebuilt = eval(text, dict(vars(mc.flatness.trajectories)), names)  # noqa: S307 - our own repr
        assert rebuilt.settings == family(structure, **fields).settings and rebuilt.loops == tuple(structure)
