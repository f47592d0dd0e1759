import builtins
import os
import pickle
import pickletools
import struct
import sys
import types

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tofg_data.nuplan.calibration import (
    MAX_BLOB_BYTES,
    dump_distortion,
    dump_intrinsic,
    dump_rotation,
    dump_translation,
    load_calibration_blob,
)
from tofg_data.nuplan.errors import NuPlanFormatError

DEVKIT = "nuplan.database.common.data_types"
WHERE = dict(path="/data/log.db", table="lidar", column="translation", row="0123456789abcdef")
K = [[1545.0, 0.0, 960.0], [0.0, 1545.0, 560.0], [0.0, 0.0, 1.0]]
finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


def globals_of(blob: bytes) -> list[str]:
    """The module.name of every GLOBAL / STACK_GLOBAL, in order."""
    names, strings = [], []
    for op, arg, _ in pickletools.genops(blob):
        if op.name in ("SHORT_BINUNICODE", "BINUNICODE", "UNICODE"):
            strings.append(arg)
        elif op.name == "STACK_GLOBAL":
            names.append(f"{strings[-2]}.{strings[-1]}")
        elif op.name == "GLOBAL":
            names.append(arg.replace(" ", "."))
    return names


def opcodes(blob: bytes) -> list[tuple[str, object]]:
    """Opcodes and arguments, without FRAME, with numpy 2's module name spelled as numpy 1's."""
    out = []
    for op, arg, _ in pickletools.genops(blob):
        if op.name == "FRAME":
            continue
        out.append((op.name, "numpy.core.multiarray" if arg == "numpy._core.multiarray" else arg))
    return out


@pytest.fixture
def devkit_classes(monkeypatch):
    """Stand-ins for the devkit's data_types classes, importable only for this test."""
    names = ["nuplan", "nuplan.database", "nuplan.database.common", DEVKIT]
    for name in names:
        monkeypatch.setitem(sys.modules, name, types.ModuleType(name))
    module = sys.modules[DEVKIT]
    for cls in ("Translation", "Rotation", "CameraIntrinsic"):
        setattr(module, cls, type(cls, (list,), {"__module__": DEVKIT}))
    return module


# ---- writer -----------------------------------------------------------------------------------


def test_dump_globals_are_the_real_files_names():
    assert globals_of(dump_translation([1.5, -2.0, 3.25])) == [
        f"{DEVKIT}.Translation",
        "numpy.core.multiarray.scalar",
        "numpy.dtype",
    ]
    assert globals_of(dump_rotation([1.0, 0.0, 0.0, 0.0])) == [
        f"{DEVKIT}.Rotation",
        "numpy.core.multiarray.scalar",
        "numpy.dtype",
    ]
    assert globals_of(dump_intrinsic(K)) == [f"{DEVKIT}.CameraIntrinsic"]
    assert globals_of(dump_distortion([0.1, -0.2, 0.001, 0.0, 0.05])) == []


def test_dump_uses_protocol_5_in_one_frame():
    blob = dump_translation([1.5, -2.0, 3.25])
    assert blob[:2] == b"\x80\x05"
    assert blob[2:3] == b"\x95" and struct.unpack("<Q", blob[3:11])[0] == len(blob) - 11
    assert blob[-1:] == b"."


def test_dump_matches_cpython_pickler_for_devkit_classes(devkit_classes):
    t, r, d = [1.5, -2.0, 3.25], [0.9, 0.1, -0.2, 0.3], [0.1, -0.2, 0.001, 0.0, 0.05]
    reference = {
        "translation": pickle.dumps(devkit_classes.Translation(np.float64(v) for v in t), protocol=5),
        "rotation": pickle.dumps(devkit_classes.Rotation(np.float64(v) for v in r), protocol=5),
        "intrinsic": pickle.dumps(devkit_classes.CameraIntrinsic([list(row) for row in K]), protocol=5),
        "distortion": pickle.dumps(list(d), protocol=5),
    }
    ours = {
        "translation": dump_translation(t),
        "rotation": dump_rotation(r),
        "intrinsic": dump_intrinsic(K),
        "distortion": dump_distortion(d),
    }
    for name in reference:
        assert opcodes(ours[name]) == opcodes(reference[name]), name
    # where no numpy module name is involved the bytes are identical
    assert ours["intrinsic"] == reference["intrinsic"]
    assert ours["distortion"] == reference["distortion"]


def test_dump_needs_no_devkit_and_leaves_no_module_behind():
    before = {name for name in sys.modules if name.split(".")[0] == "nuplan"}
    dump_translation([1.0, 2.0, 3.0])
    dump_rotation([1.0, 0.0, 0.0, 0.0])
    dump_intrinsic(K)
    after = {name for name in sys.modules if name.split(".")[0] == "nuplan"}
    assert after == before


def test_dump_is_deterministic():
    assert dump_translation([1.5, -2.0, 3.25]) == dump_translation(np.array([1.5, -2.0, 3.25]))
    assert dump_intrinsic(K) == dump_intrinsic(np.array(K))


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: dump_translation([1.0, 2.0]), r"translation must have shape \(3,\)"),
        (lambda: dump_translation([1.0, float("nan"), 2.0]), "translation must be finite"),
        (lambda: dump_rotation([0.0, 0.0, 0.0, 0.0]), "non-zero"),
        (lambda: dump_intrinsic([[1.0, 0.0], [0.0, 1.0]]), r"intrinsic must have shape \(3, 3\)"),
        (lambda: dump_distortion([0.0] * 4), r"distortion must have shape \(5,\)"),
        (lambda: dump_distortion([0.0, 0.0, float("inf"), 0.0, 0.0]), "distortion must be finite"),
    ],
)
def test_dump_rejects_bad_values(call, message):
    with pytest.raises(ValueError, match=message):
        call()


# ---- reader -----------------------------------------------------------------------------------


@given(st.lists(finite, min_size=3, max_size=3), st.lists(finite, min_size=4, max_size=4).filter(any))
def test_round_trip_exact(t, r):
    assert load_calibration_blob(dump_translation(t), **WHERE) == [float(v) for v in t]
    got = load_calibration_blob(dump_rotation(r), **{**WHERE, "column": "rotation"})
    assert got == [float(v) for v in r]
    assert all(type(v) is float for v in got)


def test_round_trip_intrinsic_and_distortion():
    assert load_calibration_blob(dump_intrinsic(K), **{**WHERE, "table": "camera", "column": "intrinsic"}) == K
    d = [-0.356, 0.172, 0.00031, 0.00018, -0.045]
    assert load_calibration_blob(dump_distortion(d), **{**WHERE, "table": "camera", "column": "distortion"}) == d


@pytest.mark.parametrize("protocol", range(6))
def test_loads_every_protocol_of_devkit_objects(devkit_classes, protocol):
    t = devkit_classes.Translation(np.float64(v) for v in [1.5, -2.0, 3.25])
    k = devkit_classes.CameraIntrinsic([list(row) for row in K])
    assert load_calibration_blob(pickle.dumps(t, protocol=protocol), **WHERE) == [1.5, -2.0, 3.25]
    assert load_calibration_blob(pickle.dumps(k, protocol=protocol), **{**WHERE, "column": "intrinsic"}) == K


@pytest.mark.parametrize("protocol", range(6))
def test_loads_plain_lists(protocol):
    # the devkit tolerates plain lists; Python ints become floats
    blob = pickle.dumps([1, 2.5, np.float64(-3.0)], protocol=protocol)
    assert load_calibration_blob(blob, **WHERE) == [1.0, 2.5, -3.0]


class _Evil:
    def __init__(self, func, *args):
        self.func, self.args = func, args

    def __reduce__(self):
        return self.func, self.args


@pytest.mark.parametrize(
    "blob, forbidden",
    [
        (pickle.dumps(_Evil(os.system, "echo owned"), protocol=5), f"{os.system.__module__}.system"),
        (pickle.dumps(_Evil(builtins.eval, "1 + 1"), protocol=5), "builtins.eval"),
        (pickle.dumps(_Evil(builtins.__import__, "os"), protocol=2), "__builtin__.__import__"),
        (b"cos\nsystem\n(S'echo owned'\ntR.", "os.system"),  # protocol 0, hand-written
        (pickle.dumps(_Evil(builtins.exec, "1"), protocol=4), "builtins.exec"),
        (pickle.dumps(_Evil(np.load, "x.npy"), protocol=5), "numpy.load"),
        # an ndarray needs a reconstructor global (its name depends on numpy's version)
        (pickle.dumps(np.zeros(3), protocol=5), globals_of(pickle.dumps(np.zeros(3), protocol=5))[0]),
    ],
)
def test_refuses_forbidden_globals(blob, forbidden):
    with pytest.raises(NuPlanFormatError) as info:
        load_calibration_blob(blob, **WHERE)
    err = info.value
    assert (err.path, err.table, err.column, err.row) == ("/data/log.db", "lidar", "translation", "0123456789abcdef")
    assert str(err) == (
        "/data/log.db, table lidar, column translation, row 0123456789abcdef: "
        f"calibration pickle refers to forbidden global {forbidden}"
    )


@pytest.mark.parametrize("scalar", [np.str_("abc"), np.bool_(True), np.complex128(1j), np.datetime64(1, "s")])
def test_refuses_non_numeric_numpy_scalars(scalar):
    blob = pickle.dumps([scalar, 1.0, 2.0], protocol=5)
    assert "numpy._core.multiarray.scalar" in globals_of(blob)
    with pytest.raises(
        NuPlanFormatError, match="not a valid pickle: UnpicklingError: numpy scalar allowed for numeric"
    ):
        load_calibration_blob(blob, **WHERE)


@pytest.mark.parametrize(
    "blob, column, message",
    [
        (dump_translation([1.0, 2.0, 3.0])[:-5], "translation", "not a valid pickle"),
        (b"", "translation", "not a valid pickle"),
        (pickle.dumps({"x": 1.0}, protocol=5), "translation", "not a list of finite numbers"),
        (pickle.dumps(["1.0", 2.0, 3.0], protocol=5), "translation", "not a list of finite numbers"),
        (pickle.dumps([True, 2.0, 3.0], protocol=5), "translation", "not a list of finite numbers"),
        (pickle.dumps([float("nan"), 2.0, 3.0], protocol=5), "translation", "not a list of finite numbers"),
        (pickle.dumps([10**400, 2.0, 3.0], protocol=5), "translation", "not a list of finite numbers"),
        (pickle.dumps([[[1.0]]], protocol=5), "intrinsic", "not a list of finite numbers"),
        (dump_translation([1.0, 2.0, 3.0]), "rotation", r"shape \(3,\), expected \(4,\)"),
        (dump_intrinsic(K), "translation", r"shape \(3, 3\), expected \(3,\)"),
        (pickle.dumps([[1.0, 2.0, 3.0], [1.0], 5.0], protocol=5), "intrinsic", r"shape \(3, -1\), expected \(3, 3\)"),
        (b"\x80\x05" + b"N" * (MAX_BLOB_BYTES + 1), "translation", f"more than the {MAX_BLOB_BYTES} allowed"),
    ],
)
def test_refuses_malformed_blobs(blob, column, message):
    with pytest.raises(NuPlanFormatError, match=message) as info:
        load_calibration_blob(blob, **{**WHERE, "column": column})
    assert str(info.value).startswith(f"/data/log.db, table lidar, column {column}, row 0123456789abcdef: ")


def test_refuses_non_bytes():
    with pytest.raises(NuPlanFormatError, match="calibration value is str, expected a pickle BLOB"):
        load_calibration_blob("abc", **WHERE)  # type: ignore[arg-type]
