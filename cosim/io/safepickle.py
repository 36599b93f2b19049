"""Pickles read as plain data only: builtin containers, numbers, strings and plain numpy arrays, within limits.

``collections.defaultdict`` is read as a plain dict where its default factory is a builtin type (the factory is
a stand-in that cannot be called).

A pickle names the callables that rebuild its objects, so loading one can run arbitrary code; numpy's own
reconstructors are unsafe too (a dtype rebuilt from a crafted state can claim no object fields over raw bytes, and
reading an element then dereferences an attacker-chosen pointer). Here, ``find_class`` admits only stand-ins for
numpy's dtype, array and scalar reconstructors. A dtype is accepted only of a plain kind (booleans, integers,
floats, complex numbers, fixed-size strings: no fields, no subarrays, no objects) and only with exactly the state
a genuine dtype of that kind pickles to; an array only with such a dtype and exactly as many data bytes as its
shape needs. Once loaded, the object tree is walked once: stand-ins become real numpy objects, and the tree's
size as it would expand (shared sublists counted at every use) and its nesting depth are capped, so that a small
pickle of shared nested lists cannot grow into gigabytes when converted.
"""

from __future__ import annotations

import io
import math
import pickle
from pathlib import Path

import numpy as np

from cosim.errors import CosimError

MAX_FILE_BYTES = 512 * 2 ** 20
MAX_DEPTH = 64
#: Containers' elements counted as the tree would expand (arrays count as one element each).
MAX_ELEMENTS = 20_000_000
#: numpy dtype kinds of plain values: bool, signed and unsigned integers, floats, complex, bytes and unicode strings.
PLAIN_KINDS = frozenset("biufcSU")


class _Refused(Exception):
    """A payload outside what is admitted (turned into a CosimError naming the file)."""


class _DType:
    """Stand-in for ``numpy.dtype(name, align, copy)``; real once its state is checked (pickle's BUILD)."""

    def __init__(self, name, align=False, copy=True):
        if not isinstance(name, str) or len(name) > 8:
            raise _Refused(f"dtype {name!r}")
        try:
            base = np.dtype(name)
        except TypeError:
            raise _Refused(f"dtype {name!r}") from None
        if base.kind not in PLAIN_KINDS or base.fields is not None or base.subdtype is not None:
            raise _Refused(f"dtype {name!r} (only plain numbers and strings are admitted)")
        self.base = base
        self.dtype: np.dtype | None = None

    def __setstate__(self, state) -> None:
        if not isinstance(state, tuple) or len(state) < 2 or state[1] not in ("<", ">", "|", "="):
            raise _Refused(f"dtype state {state!r}")
        genuine = self.base.newbyteorder(state[1]) if state[1] in "<>" else self.base
        if genuine.__reduce__()[2] != state:
            raise _Refused(f"dtype {self.base.str} with the state {state!r} (not what numpy writes)")
        self.dtype = genuine

    def real(self) -> np.dtype:
        return self.dtype if self.dtype is not None else self.base


class _Array:
    """Stand-in for numpy's ``_reconstruct(ndarray, shape, typecode)``; filled by its checked state."""

    def __init__(self, cls, shape, typecode):
        if cls is not np.ndarray:
            raise _Refused(f"array subclass {cls!r}")
        self.array: np.ndarray | None = None

    def __setstate__(self, state) -> None:
        try:
            version, shape, dtype, fortran, data = state
        except (TypeError, ValueError):
            raise _Refused("array state") from None
        if version != 1 or not isinstance(dtype, _DType):
            raise _Refused(f"array state of version {version!r} with dtype {dtype!r}")
        if not (isinstance(shape, tuple) and all(isinstance(n, int) and n >= 0 for n in shape) and len(shape) <= 32):
            raise _Refused(f"array shape {shape!r}")
        real = dtype.real()
        if not isinstance(data, bytes) or len(data) != math.prod(shape) * real.itemsize:
            raise _Refused(f"array data of {len(data) if isinstance(data, bytes) else type(data).__name__} bytes "
                           f"for shape {shape} of {real.str}")
        self.array = np.frombuffer(data, dtype=real).reshape(shape, order="F" if fortran else "C").copy(order="A")


def _scalar(dtype, data):
    """Stand-in for numpy's scalar reconstructor."""
    if not isinstance(dtype, _DType) or not isinstance(data, bytes) or len(data) != dtype.real().itemsize:
        raise _Refused("numpy scalar")
    return np.frombuffer(data, dtype=dtype.real())[0]


class _Factory:
    """Stand-in for a builtin type named as a ``defaultdict``'s default factory; not callable, so a pickle cannot
    use it for anything else."""

    def __init__(self, name: str):
        self.name = name


def _defaultdict(factory=None, *rest):
    """Stand-in for ``collections.defaultdict(factory)``: a plain dict (pickle then sets its items), since the
    loaded data is read, never extended by lookups. Real exports hold them (ScenarioNet's Waymo metadata)."""
    if rest or not (factory is None or isinstance(factory, _Factory)):
        raise _Refused(f"defaultdict with the default factory {factory!r}")
    return {}


#: numpy's reconstructors under their numpy 1.x and 2.x module names; collections.defaultdict of builtin types.
_ADMITTED = {("numpy", "dtype"): _DType, ("numpy", "ndarray"): np.ndarray,
             ("collections", "defaultdict"): _defaultdict}
for _name in ("int", "float", "str", "bool", "list", "dict", "set", "tuple"):
    _ADMITTED[("builtins", _name)] = _ADMITTED[("__builtin__", _name)] = _Factory(_name)
# protocols 0-2 name the builtins as Python 2 did
_ADMITTED[("__builtin__", "long")], _ADMITTED[("__builtin__", "unicode")] = _Factory("int"), _Factory("str")
for _core in ("numpy.core.multiarray", "numpy._core.multiarray"):
    _ADMITTED[(_core, "_reconstruct")] = _Array
    _ADMITTED[(_core, "scalar")] = _scalar


class _Unpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) in _ADMITTED:
            return _ADMITTED[(module, name)]
        raise _Refused(f"{module}.{name} (only plain data and numpy arrays are admitted)")


def _finish(obj, memo: dict[int, tuple[object, object, int]], depth: int) -> tuple[object, int]:
    """(obj with stand-ins made real, its expanded element count); shared objects are converted once. The memo
    keeps every original alive, so that no id is reused while the walk runs."""
    key = id(obj)
    if key in memo:
        return memo[key][1:]
    if depth > MAX_DEPTH:
        raise _Refused(f"nesting deeper than {MAX_DEPTH}")
    if isinstance(obj, _Array):
        if obj.array is None:
            raise _Refused("an array without its data")
        out = (obj.array, 1)
    elif isinstance(obj, _DType):
        out = (obj.real(), 1)
    elif isinstance(obj, list | tuple | set | frozenset):
        items, count = [], len(obj)
        for item in obj:
            value, n = _finish(item, memo, depth + 1)
            items.append(value)
            count += n
            if count > MAX_ELEMENTS:
                raise _Refused(f"more than {MAX_ELEMENTS:,} elements")
        if isinstance(obj, list):
            obj[:] = items
            out = (obj, count)
        else:
            out = (type(obj)(items), count)
    elif isinstance(obj, dict):
        count = len(obj)
        for k in list(obj):
            value, n = _finish(obj[k], memo, depth + 1)
            obj[k] = value
            count += n
            if count > MAX_ELEMENTS:
                raise _Refused(f"more than {MAX_ELEMENTS:,} elements")
        out = (obj, count)
    else:
        out = (obj, 1)
    memo[key] = (obj, *out)
    return out


def load_plain(path: str | Path):
    """The plain-data object a pickle file holds; a one-line CosimError naming the file for anything else."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise CosimError(f"pickle of {size:,} bytes is over the {MAX_FILE_BYTES:,}-byte limit", path)
        data = path.read_bytes()
    except FileNotFoundError:
        raise CosimError("no such file", path) from None
    except OSError as err:
        raise CosimError(f"unreadable file: {err}", path) from None
    try:
        obj = _Unpickler(io.BytesIO(data)).load()
        return _finish(obj, {}, 0)[0]
    except _Refused as err:
        raise CosimError(f"refused to load {err} from a pickle", path) from None
    except RecursionError:
        raise CosimError(f"refused to load a pickle nested deeper than {MAX_DEPTH}", path) from None
    except Exception as err:  # a corrupt pickle raises any of a dozen types
        raise CosimError(f"corrupt pickle: {type(err).__name__}: {err}", path) from None
