"""Feature sets: sorted ``-DKEY=value`` options, every key present, features.h refusing a missing key."""

from __future__ import annotations

import re
from dataclasses import fields

import numpy as np
import pyopencl as cl
import pytest

from clsdf import codegen
from hostsched.features import FeatureSet
from hostsched.program import CACHE, BuildError, build, expand_includes
from tests.conftest import REPO
from tests.util import scene

_OPTION = re.compile(r"-D([A-Z][A-Z0-9_]*)=(-?\d+)\Z")
# "#ifndef KEY" directly followed by '#error "... KEY ..."': the check features.h makes for each build key.
_CHECK = re.compile(r"^\s*#\s*ifndef\s+(\w+)\s*\n\s*#\s*error\s+\"([^\"]*)\"", re.M)


def _checked_keys() -> dict[str, str]:
    """features.h's checks: key -> its #error message (the include guard has no #error and is left out)."""
    text = (REPO / "kernels" / "include" / "features.h").read_text()
    return {m.group(1): m.group(2) for m in _CHECK.finditer(text)}


def _parse(options: list[str]) -> list[tuple[str, int]]:
    out = []
    for o in options:
        m = _OPTION.match(o)
        assert m, f"option {o!r} is not of the form -DKEY=value"
        out.append((m.group(1), int(m.group(2))))
    return out


@pytest.mark.parametrize(
    "fs",
    [FeatureSet(), FeatureSet(pw=16, clsdf_builtins=1, has_analytic=1, id_bits=16, relax=1, n_objects=300)],
    ids=["defaults", "all-on"],
)
def test_options_sorted_complete_and_well_formed(fs):
    pairs = _parse(fs.options())
    names = [k for k, _ in pairs]
    assert names == sorted(names)
    assert names == FeatureSet.keys()
    assert len(set(names)) == len(names)
    # Every field, upper-cased, with its own value: 0 when off is still emitted.
    assert dict(pairs) == {f.name.upper(): getattr(fs, f.name) for f in fields(FeatureSet)}


def test_keys_sorted_and_upper():
    keys = FeatureSet.keys()
    assert keys == sorted(keys)
    assert all(k == k.upper() for k in keys)


def test_same_set_same_options():
    a = FeatureSet(pw=16, has_mesh=1)
    b = FeatureSet().with_(has_mesh=1, pw=16)
    assert a == b and a.options() == b.options()
    assert a.with_(has_mesh=0).options() != a.options()


def test_features_h_checks_exactly_the_keys():
    checks = _checked_keys()
    assert set(checks) == set(FeatureSet.keys())
    for key, message in checks.items():
        assert key in message  # the #error names the key it wants


def test_invalid_values_refused():
    with pytest.raises(ValueError, match="pw"):
        FeatureSet(pw=3)
    with pytest.raises(ValueError, match="id_bits"):
        FeatureSet(id_bits=32)
    with pytest.raises(TypeError, match="relax"):
        FeatureSet(relax=True)


def test_every_if_in_kernels_tests_a_key_or_a_local_macro():
    """A ``#if NAME`` on a name that is neither a build key nor defined in the kernels is 0 silently."""
    kdir = REPO / "kernels"
    texts = [p.read_text() for p in sorted(kdir.glob("*.cl")) + sorted((kdir / "include").glob("*.h"))]
    # Generated headers define some names too (each kernel that tests one fails its build without it).
    from hostsched.stages.light_cull import cull_header

    gen = [cull_header((0,), 10), cull_header((0,), 300)]
    defined = {m for t in texts + gen for m in re.findall(r"^\s*#\s*define\s+(\w+)", t, re.M)}
    # ... and stages' own build options (-DNAME=...).
    from hostsched.stages.light_cull import lanes_options
    from hostsched.stages.upsample import samples_options

    stage_options = samples_options(0) + samples_options(1) + lanes_options(1) + lanes_options(8)
    defined |= {m for o in stage_options for m in re.findall(r"^-D(\w+)=", o)}
    used = set()
    for t in texts:
        for expr in re.findall(r"^\s*#\s*(?:if|elif)\b(.*)$", t, re.M):
            expr = re.sub(r"defined\s*\(?\s*\w+\s*\)?", "", expr.split("/*")[0])
            used |= {w for w in re.findall(r"[A-Za-z_]\w*", expr)}
    unknown = used - set(FeatureSet.keys()) - defined
    assert not unknown, f"#if on names that are neither build keys nor defined: {sorted(unknown)}"


def _options_without(key: str) -> list[str]:
    opts = FeatureSet(pw=16, has_analytic=1, n_objects=1).options()
    rest = [o for o in opts if not o.startswith(f"-D{key}=")]
    assert len(rest) == len(opts) - 1
    return rest


@pytest.mark.parametrize("key", FeatureSet.keys())
def test_shade_build_missing_key_names_it(device, key):
    with pytest.raises(BuildError) as exc:
        build(device.context, "shade", _options_without(key))
    assert f"build key {key} missing" in str(exc.value)


def test_trace_build_missing_key_names_it(device):
    gen = {"scene.h": codegen.generate(scene([{"shape": {"sphere": {"radius": 1.0}}}]), np.zeros(3)).header}
    with pytest.raises(BuildError) as exc:
        build(device.context, "trace", _options_without("RELAX"), gen)
    assert "build key RELAX missing" in str(exc.value)


def test_complete_options_build(device):
    """The positive control: with every key the same header compiles and the typedef follows ID_BITS."""
    src = expand_includes(
        '#include "features.h"\n'
        "kernel void k(global int *out) { out[0] = (int)sizeof(obj_id_t); out[1] = ID_NONE; }\n"
    )
    for bits, size, none in ((8, 1, 255), (16, 2, 65535)):
        prg = CACHE.program(device.context, src, FeatureSet(id_bits=bits).options())
        out = np.zeros(2, np.int32)
        buf = cl.Buffer(device.context, cl.mem_flags.WRITE_ONLY, out.nbytes)
        CACHE.kernel(prg, "k")(device.queue, (1,), None, buf)
        cl.enqueue_copy(device.queue, out, buf)
        assert out.tolist() == [size, none]
