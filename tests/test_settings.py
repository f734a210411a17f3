"""Settings: defaults, presets, the priority order, coercion, and one-line errors with nearest-name hints."""

from __future__ import annotations

import pytest

from clsdf.errors import UserError
from clsdf.settings import PRESETS, SPEC, Settings
from tests.util import scene


def test_defaults_complete():
    s = Settings()
    assert set(s) == set(SPEC) and len(s) == len(SPEC)
    for k, knob in SPEC.items():
        assert s[k] == knob.default
        # Every default lies inside its own range and has its own type.
        if isinstance(knob.kind, tuple):
            assert knob.default in knob.kind
        else:
            assert type(knob.default) is knob.kind
            assert (knob.lo is None or knob.default >= knob.lo) and (
                knob.hi is None or knob.default <= knob.hi
            )
    assert s.diff() == {}
    assert Settings.build() == s


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_apply_and_validate(name):
    s = Settings.build(preset=name)
    for k, v in PRESETS[name].items():
        assert s[k] == v
        Settings._check(k, v, "preset")  # a preset's values pass the same checks as the user's
    assert s.diff() == {k: v for k, v in PRESETS[name].items() if v != SPEC[k].default}


def test_reference_preset_is_finer_than_fast():
    ref, fast = Settings.build(preset="reference"), Settings.build(preset="fast")
    assert ref["trace.max_steps"] > fast["trace.max_steps"]
    assert ref["trace.hit_epsilon"] < fast["trace.hit_epsilon"]


def test_priority_defaults_preset_scene_overrides():
    key = "trace.max_steps"
    assert Settings.build()[key] == 250
    assert Settings.build(preset="fast")[key] == 96
    assert Settings.build(preset="fast", scene_settings=[(key, 120)])[key] == 120
    s = Settings.build(preset="fast", scene_settings=[(key, 120)], overrides=[f"{key}=77"])
    assert s[key] == 77
    # Keys the higher levels do not mention keep the lower level's value.
    assert s["trace.normal"] == "forward" and s["trace.relax"] == 1.2
    # A mapping of overrides works like --set strings.
    assert Settings.build(scene_settings=[(key, 120)], overrides={key: 64})[key] == 64


def test_scene_settings_table_reaches_the_renderer_defaults():
    sc = scene(
        [{"shape": {"sphere": {"radius": 1.0}}}], settings={"trace.max_steps": 31, "shade.exposure": 2}
    )
    s = Settings.build(scene_settings=sc.settings)
    assert s["trace.max_steps"] == 31 and s["shade.exposure"] == 2.0


@pytest.mark.parametrize(
    ("key", "text", "want"),
    [
        ("trace.max_steps", "128", 128),
        ("trace.max_steps", "0x40", 64),
        ("trace.max_steps", 64.0, 64),  # an integral float from TOML
        ("trace.hit_epsilon", "0.25", 0.25),
        ("trace.hit_epsilon", 1, 1.0),
        ("trace.hit_epsilon", "1e-2", 0.01),
        ("trace.normal", "tetra", "tetra"),
        ("shade.exposure", " 2 ", 2.0),
    ],
)
def test_coercion(key, text, want):
    v = Settings.build(overrides={key: text} if not isinstance(text, str) else [f"{key}={text}"])[key]
    assert v == want and type(v) is type(want)


@pytest.mark.parametrize(
    ("override", "needles"),
    [
        (
            "trace.max_step=10",
            [
                "--set",
                "unknown setting 'trace.max_step'",
                "did you mean 'trace.max_steps'",
                "expected one of:",
            ],
        ),
        ("shade.exposur=1", ["did you mean 'shade.exposure'"]),
        ("trace.max_steps=many", ["--set", "trace.max_steps", "'many'", "not an integer"]),
        ("trace.max_steps=1.5", ["trace.max_steps", "not an integer"]),
        ("trace.max_steps=0", ["out of range", "expected 1 to 100000"]),
        ("trace.relax=3", ["trace.relax", "out of range", "1.0 to 1.95"]),
        ("trace.hit_epsilon=-1", ["out of range"]),
        ("trace.hit_epsilon=nan", ["expected a finite number"]),
        ("trace.far=inf", ["expected a finite number"]),
        ("trace.normal=sobel", ["trace.normal", "'sobel'", "expected one of: central, forward, tetra"]),
        ("trace.max_steps", ["expected key=value"]),
    ],
)
def test_override_errors(override, needles):
    with pytest.raises(UserError) as exc:
        Settings.build(overrides=[override])
    msg = str(exc.value)
    assert "\n" not in msg
    for n in needles:
        assert n in msg, msg


def test_all_choices_listed_for_unknown_key():
    with pytest.raises(UserError) as exc:
        Settings.build(overrides=["zzz=1"])
    msg = str(exc.value)
    assert "did you mean" not in msg  # nothing is close
    for k in SPEC:
        assert k in msg


def test_scene_errors_name_the_scene():
    with pytest.raises(UserError, match=r"room\.toml: \[settings\]: unknown setting 'trace\.maxsteps'"):
        Settings.build(scene_settings=[("trace.maxsteps", 3)], scene_where="room.toml: [settings]")
    with pytest.raises(UserError, match="is a boolean"):
        Settings.build(scene_settings=[("trace.max_steps", True)])
    with pytest.raises(UserError, match="expected a number"):
        Settings.build(scene_settings=[("shade.ambient", (1, 2))])
    with pytest.raises(UserError, match="expected one of: central, forward, tetra"):
        Settings.build(scene_settings=[("trace.normal", 3)])


def test_unknown_preset():
    with pytest.raises(UserError) as exc:
        Settings.build(preset="fastest")
    msg = str(exc.value)
    assert "--preset" in msg and "'fastest'" in msg and "balanced, fast, reference" in msg


def test_immutable_replace_and_diff():
    s = Settings()
    t = s.replace(**{"trace.max_steps": 64})
    assert s["trace.max_steps"] == 250 and t["trace.max_steps"] == 64
    assert t.diff() == {"trace.max_steps": 64}
    with pytest.raises(UserError, match="out of range"):
        s.replace(**{"trace.max_steps": -1})
    with pytest.raises(TypeError):
        s["trace.max_steps"] = 1  # type: ignore[index]
