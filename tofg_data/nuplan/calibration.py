"""The pickled calibration blobs of nuPlan's ``lidar`` and ``camera`` tables (docs/NUPLAN_FORMAT.md §1.2).

Real files hold pickles of the devkit's ``nuplan.database.common.data_types`` list subclasses
(``Translation``, ``Rotation``, ``CameraIntrinsic``), translation/rotation items as numpy float64
scalars, and ``distortion`` as a plain list. We never run ``pickle.loads`` on them: the reader is an
``Unpickler`` whose ``find_class`` resolves a short allow-list to harmless, argument-checking
callables, so a blob can build lists of numbers and nothing else.

The writer emits the same opcode stream that CPython's pickler (protocol 5) produces for the
devkit's classes under numpy 1.x, which wrote the real files, by assembling the few opcodes
directly. That needs neither the devkit nor a stub module in ``sys.modules`` (pickle's C pickler
insists on importing a class's module), is thread-safe, and gives the same bytes whatever numpy
this process has (numpy 2 itself would write ``numpy._core.multiarray``, which numpy 1 cannot load).
"""

from __future__ import annotations

import io
import math
import pickle
import struct
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from tofg_data.nuplan.errors import NuPlanFormatError

MAX_BLOB_BYTES = 64 * 1024  # real blobs are a few hundred bytes; bound before unpickling
DEVKIT_MODULE = "nuplan.database.common.data_types"
NUMPY_SCALAR_MODULE = "numpy.core.multiarray"  # as numpy 1.x names it in real files

# the value shape each calibration column must decode to
COLUMN_SHAPES: dict[str, tuple[int, ...]] = {
    "translation": (3,),
    "rotation": (4,),
    "intrinsic": (3, 3),
    "distortion": (5,),
}


def _reconstruct_list(cls: type, base: type, state: Any) -> list:
    """``copyreg._reconstructor`` as protocol 0/1 pickles use it, limited to lists."""
    if cls is not list or base is not list:
        raise pickle.UnpicklingError("copyreg._reconstructor allowed for list subclasses only")
    return list(state)


def _encode_latin1(text: Any, encoding: Any) -> bytes:
    """``_codecs.encode`` as protocol 0-2 pickles use it to spell bytes."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise pickle.UnpicklingError("_codecs.encode allowed for (str, 'latin1') only")
    return text.encode("latin1")


def _numpy_scalar(dtype: Any, data: Any = None) -> float:
    """``numpy.core.multiarray.scalar`` limited to numeric dtypes, returned as a Python float."""
    if (
        not isinstance(dtype, np.dtype)
        or dtype.kind not in "fiu"
        or not isinstance(data, bytes)
        or len(data) != dtype.itemsize
    ):
        raise pickle.UnpicklingError("numpy scalar allowed for numeric dtypes with matching bytes only")
    return float(np.frombuffer(data, dtype=dtype)[0])


_ALLOWED: dict[tuple[str, str], Callable[..., Any] | type] = {
    (DEVKIT_MODULE, "Translation"): list,
    (DEVKIT_MODULE, "Rotation"): list,
    (DEVKIT_MODULE, "CameraIntrinsic"): list,
    ("numpy.core.multiarray", "scalar"): _numpy_scalar,
    ("numpy._core.multiarray", "scalar"): _numpy_scalar,
    ("numpy", "dtype"): np.dtype,
    # protocols 0 and 1 rebuild list subclasses with copyreg._reconstructor(cls, list, items),
    # under Python 2 names (find_class sees them before pickle's own 2-to-3 renaming)
    ("copy_reg", "_reconstructor"): _reconstruct_list,
    ("copyreg", "_reconstructor"): _reconstruct_list,
    ("__builtin__", "list"): list,
    ("builtins", "list"): list,
    ("_codecs", "encode"): _encode_latin1,  # protocols 0-2 spell bytes this way
}


class _CalibrationUnpickler(pickle.Unpickler):
    """An unpickler that can only build lists, numbers and numpy dtypes."""

    def find_class(self, module: str, name: str) -> Any:
        try:
            return _ALLOWED[(module, name)]
        except KeyError:
            raise _ForbiddenGlobal(f"{module}.{name}") from None

    def persistent_load(self, pid: Any) -> Any:
        raise pickle.UnpicklingError("persistent ids are not allowed")


class _ForbiddenGlobal(pickle.UnpicklingError):
    def __init__(self, qualified_name: str) -> None:
        super().__init__(qualified_name)
        self.qualified_name = qualified_name


def load_calibration_blob(blob: bytes, *, path: Path | str, table: str, column: str, row: int | str | None) -> list:
    """Decode one calibration pickle to nested lists of Python floats, safely.

    Allows only the devkit's three ``data_types`` classes (read as ``list``), plain lists, numpy
    float scalars and dtypes, and the helpers protocols 0-2 need for them. The result must have
    the shape of ``COLUMN_SHAPES[column]`` (e.g. 3 for translation, 3x3 for intrinsic) when the
    column is one of those. Anything else raises NuPlanFormatError naming the file, table,
    column and row.
    """

    def fail(reason: str) -> NuPlanFormatError:
        return NuPlanFormatError(path, reason, table=table, column=column, row=row)

    if not isinstance(blob, (bytes, bytearray, memoryview)):
        raise fail(f"calibration value is {type(blob).__name__}, expected a pickle BLOB")
    if len(blob) > MAX_BLOB_BYTES:
        raise fail(f"calibration blob is {len(blob)} bytes, more than the {MAX_BLOB_BYTES} allowed")
    try:
        value = _CalibrationUnpickler(io.BytesIO(bytes(blob))).load()
    except _ForbiddenGlobal as exc:
        raise fail(f"calibration pickle refers to forbidden global {exc.qualified_name}") from None
    except Exception as exc:  # any malformed pickle, whatever the opcode that broke
        raise fail(f"calibration blob is not a valid pickle: {type(exc).__name__}: {exc}") from None
    numbers = _as_float_lists(value, depth=2)
    if numbers is None:
        raise fail("calibration pickle is not a list of finite numbers (or of lists of them)")
    shape = COLUMN_SHAPES.get(column)
    if shape is not None and _shape(numbers) != shape:
        raise fail(f"calibration value has shape {_shape(numbers)}, expected {shape}")
    return numbers


def _as_float_lists(value: Any, depth: int) -> list | None:
    """Nested lists (at most ``depth`` deep) of finite numbers as floats, or None if not that."""
    if type(value) is not list:
        return None
    out: list = []
    for item in value:
        if isinstance(item, (float, int)) and not isinstance(item, bool):
            try:
                number = float(item)
            except OverflowError:  # a pickled int too large for a float
                return None
            if not math.isfinite(number):
                return None
            out.append(number)
        elif depth > 1:
            inner = _as_float_lists(item, depth - 1)
            if inner is None:
                return None
            out.append(inner)
        else:
            return None
    return out


def _shape(value: list) -> tuple[int, ...]:
    """(n,) for a flat list, (n, m) for n lists of m, -1 where lengths or nesting disagree."""
    if all(isinstance(v, float) for v in value):
        return (len(value),)
    lengths = {len(v) if isinstance(v, list) else -1 for v in value}
    return (len(value), lengths.pop() if len(lengths) == 1 else -1)


# ---- writer: protocol-5 opcodes, spelled out -------------------------------------------------

_PROTO5 = b"\x80\x05"
_FRAME = b"\x95"
_MEMOIZE = b"\x94"
_STACK_GLOBAL = b"\x93"
_EMPTY_TUPLE = b")"
_NEWOBJ = b"\x81"
_MARK = b"("
_APPENDS = b"e"
_EMPTY_LIST = b"]"
_BINFLOAT = b"G"
_BINGET = b"h"
_TUPLE = b"t"
_TUPLE2 = b"\x86"
_TUPLE3 = b"\x87"
_REDUCE = b"R"
_BUILD = b"b"
_NEWFALSE = b"\x89"
_NEWTRUE = b"\x88"
_NONE = b"N"
_BININT1 = b"K"
_BININT = b"J"
_SHORT_BINBYTES = b"C"
_STOP = b"."


def _str(text: str) -> bytes:
    """SHORT_BINUNICODE + MEMOIZE, as the pickler writes every short string it meets first."""
    data = text.encode("utf-8")
    return b"\x8c" + bytes([len(data)]) + data + _MEMOIZE


def _global(module: str, name: str) -> bytes:
    return _str(module) + _str(name) + _STACK_GLOBAL + _MEMOIZE


def _framed(body: bytes) -> bytes:
    # the pickler puts a whole small pickle into one frame; STOP is inside it
    payload = body + _STOP
    return _PROTO5 + _FRAME + struct.pack("<Q", len(payload)) + payload


def _devkit_list_header(class_name: str) -> bytes:
    """``cls.__new__(cls)`` for a ``data_types`` list subclass: memo 0-3."""
    return _global(DEVKIT_MODULE, class_name) + _EMPTY_TUPLE + _NEWOBJ + _MEMOIZE


def _binfloat(value: float) -> bytes:
    return _BINFLOAT + struct.pack(">d", value)


def _finite_vector(values: ArrayLike, shape: tuple[int, ...], what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{what} must be finite, got {arr.tolist()}")
    return arr


def _dump_float64_list(class_name: str, values: np.ndarray) -> bytes:
    """A ``data_types`` list of numpy float64 scalars (translation, rotation)."""
    # memo 0-3 hold the class and the new object; the first scalar memoises, in order:
    # 4 module, 5 'scalar', 6 scalar(), 7 'numpy', 8 'dtype', 9 dtype, 10 'f8', 11 args, 12 dtype('f8')
    first_item = (
        _global(NUMPY_SCALAR_MODULE, "scalar")
        + _global("numpy", "dtype")
        + _str("f8")
        + _NEWFALSE
        + _NEWTRUE
        + _TUPLE3
        + _MEMOIZE
        + _REDUCE
        + _MEMOIZE
        # dtype.__setstate__ state: (version 3, byte order '<', subarray, names, fields,
        # elsize -1, alignment -1, flags 0), exactly numpy's dtype('<f8').__reduce__()[2]
        + _MARK
        + _BININT1
        + b"\x03"
        + _str("<")
        + _NONE * 3
        + _BININT
        + struct.pack("<i", -1)
        + _BININT
        + struct.pack("<i", -1)
        + _BININT1
        + b"\x00"
        + _TUPLE
        + _MEMOIZE
        + _BUILD
    )
    later_item = _BINGET + b"\x06" + _BINGET + b"\x0c"  # memo 6 = scalar(), 12 = dtype('f8')
    items = []
    for i, v in enumerate(values.tolist()):
        head = first_item if i == 0 else later_item
        data = struct.pack("<d", v)  # numpy float64 scalar bytes, little-endian as '<' says
        items.append(
            head + _SHORT_BINBYTES + bytes([len(data)]) + data + _MEMOIZE + _TUPLE2 + _MEMOIZE + _REDUCE + _MEMOIZE
        )
    return _framed(_devkit_list_header(class_name) + _MARK + b"".join(items) + _APPENDS)


def dump_translation(xyz: Sequence[float] | ArrayLike) -> bytes:
    """A ``Translation`` blob ([x, y, z] metres, numpy float64 items), as in real files."""
    return _dump_float64_list("Translation", _finite_vector(xyz, (3,), "translation"))


def dump_rotation(wxyz: Sequence[float] | ArrayLike) -> bytes:
    """A ``Rotation`` blob (quaternion [w, x, y, z], numpy float64 items), as in real files."""
    q = _finite_vector(wxyz, (4,), "rotation")
    if not np.any(q):
        raise ValueError("rotation quaternion must be non-zero")
    return _dump_float64_list("Rotation", q)


def dump_intrinsic(matrix: Sequence[Sequence[float]] | ArrayLike) -> bytes:
    """A ``CameraIntrinsic`` blob: 3 lists of 3 Python floats, as in real files."""
    k = _finite_vector(matrix, (3, 3), "intrinsic")
    rows = b"".join(
        _EMPTY_LIST + _MEMOIZE + _MARK + b"".join(_binfloat(v) for v in row) + _APPENDS for row in k.tolist()
    )
    return _framed(_devkit_list_header("CameraIntrinsic") + _MARK + rows + _APPENDS)


def dump_distortion(coefficients: Sequence[float] | ArrayLike) -> bytes:
    """A distortion blob: a plain list of 5 Python floats (k1, k2, p1, p2, k3), as in real files."""
    d = _finite_vector(coefficients, (5,), "distortion")
    return _framed(_EMPTY_LIST + _MEMOIZE + _MARK + b"".join(_binfloat(v) for v in d.tolist()) + _APPENDS)
