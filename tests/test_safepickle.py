"""The plain-data unpickler: genuine numpy payloads load exactly; crafted ones (a dtype lying about its fields, in an
array, a scalar or a track field; a nested-list bomb; short data; deep nesting; a too large file) are refused with
a one-line error, fast and with bounded memory."""

import pickle
import tracemalloc

import numpy as np
import pytest

from cosim.errors import CosimError
from cosim.io import safepickle
from cosim.io.safepickle import load_plain

RECONSTRUCT = np.zeros(0).__reduce__()[0]
SCALAR = np.float64(0.0).__reduce__()[0]
#: numpy's own state of an object dtype, and the same with its flags cleared: "no object fields" over raw bytes
OBJECT_STATE = np.dtype("O").__reduce__()[2]
LYING_STATE = (*OBJECT_STATE[:-1], 0)


class Pickled:
    """Pickles as the given reduce tuple (how a crafted payload is written)."""

    def __init__(self, *reduce):
        self.reduce = reduce

    def __reduce__(self):
        return self.reduce


def lying_dtype(name="O8", state=LYING_STATE):
    return Pickled(np.dtype, (name, False, True), state)


def lying_array(dtype=None):
    return Pickled(RECONSTRUCT, (np.ndarray, (0,), b"b"), (1, (2,), dtype or lying_dtype(), False, b"\x41" * 16))


def _write(tmp_path, obj, name="x.pkl"):
    path = tmp_path / name
    path.write_bytes(pickle.dumps(obj, protocol=4))
    return path


def test_genuine_numpy_payloads_load_exactly(tmp_path):
    doc = {"f8": np.arange(6.0).reshape(2, 3), "big": np.arange(4, dtype=">f8"), "i4": np.array([1, -2], "i4"),
           "bool": np.array([True, False]), "str": np.array(["ab", "cde"]), "fortran": np.asfortranarray(
               np.arange(6.0).reshape(2, 3)), "scalars": [np.float64(1.5), np.int64(7), np.bool_(True)],
           "shared": None, "nested": {"t": (1, "a", [2.5, None])}, "empty": np.zeros((0, 2))}
    shared = np.ones(3)
    doc["shared"] = [shared, shared]
    loaded = load_plain(_write(tmp_path, doc))
    for key in ("f8", "big", "i4", "bool", "str", "fortran", "empty"):
        assert loaded[key].dtype == doc[key].dtype and np.array_equal(loaded[key], doc[key])
    assert loaded["fortran"].flags.f_contiguous
    assert loaded["scalars"] == [1.5, 7, True] and type(loaded["scalars"][0]) is np.float64
    assert loaded["shared"][0] is loaded["shared"][1] and np.array_equal(loaded["shared"][0], shared)
    assert loaded["nested"] == {"t": (1, "a", [2.5, None])}


@pytest.mark.parametrize("payload", [
    pytest.param(lambda: {"a": lying_array()}, id="object dtype with its flags cleared, in an array"),
    pytest.param(lambda: {"a": lying_array(lying_dtype("f8", (3, "<", None, ("x",), {"x": (np.dtype("O"), 0)}, 8,
                                                                   1, 0)))}, id="float dtype claiming fields"),
    pytest.param(lambda: [Pickled(SCALAR, (lying_dtype(), b"\x41" * 8))], id="lying dtype in a scalar"),
    pytest.param(lambda: {"tracks": {"7": {"state": {"position": lying_array()}}}, "map_features": {},
                          "metadata": {}}, id="lying dtype in a track field"),
    pytest.param(lambda: lying_dtype("V8", np.dtype("V8").__reduce__()[2]), id="void dtype"),
])
def test_crafted_dtypes_are_refused(tmp_path, payload):
    path = _write(tmp_path, payload())
    with pytest.raises(CosimError, match=r"refused to load .*dtype") as err:
        load_plain(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_nested_list_bomb_is_refused_fast_and_small(tmp_path):
    bomb = [0.0]
    for _ in range(27):  # 2^27 floats once expanded, a few hundred bytes pickled
        bomb = [bomb, bomb]
    path = _write(tmp_path, {"tracks": bomb})
    assert path.stat().st_size < 2000
    tracemalloc.start()
    with pytest.raises(CosimError, match=r"more than .* elements"):
        load_plain(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 20 * 2 ** 20  # refused before expanding: as an array it would hold 1 GiB


def test_short_array_data_deep_nesting_and_large_files_are_refused(tmp_path, monkeypatch):
    short = Pickled(RECONSTRUCT, (np.ndarray, (0,), b"b"), (1, (4,), np.dtype("f8"), False, b"\x00" * 8))
    with pytest.raises(CosimError, match="array data of 8 bytes for shape"):
        load_plain(_write(tmp_path, [short]))
    deep = [1.0]
    for _ in range(200):
        deep = [deep]
    with pytest.raises(CosimError, match="nesting deeper than"):
        load_plain(_write(tmp_path, deep, "deep.pkl"))
    path = _write(tmp_path, list(range(1000)), "big.pkl")
    monkeypatch.setattr(safepickle, "MAX_FILE_BYTES", 100)
    with pytest.raises(CosimError, match="over the 100-byte limit"):
        load_plain(path)


def test_foreign_classes_are_refused(tmp_path):
    from collections import OrderedDict

    with pytest.raises(CosimError, match=r"collections\.OrderedDict"):
        load_plain(_write(tmp_path, OrderedDict(a=1)))
    with pytest.raises(CosimError, match="corrupt pickle"):
        (tmp_path / "bad.pkl").write_bytes(b"\x80\x04garbage")
        load_plain(tmp_path / "bad.pkl")


@pytest.mark.parametrize("protocol", range(pickle.HIGHEST_PROTOCOL + 1))
def test_defaultdicts_of_builtin_types_load_as_plain_dicts(tmp_path, protocol):
    """ScenarioNet's Waymo exports hold defaultdicts in their metadata: read as dicts with the same items."""
    from collections import defaultdict

    payload = {"counts": defaultdict(int, {"VEHICLE": 3}), "lists": defaultdict(list, {"a": [1.5]}),
               "none": defaultdict(None, {1: "x"})}
    path = tmp_path / "dd.pkl"
    path.write_bytes(pickle.dumps(payload, protocol=protocol))
    loaded = load_plain(path)
    assert loaded == {"counts": {"VEHICLE": 3}, "lists": {"a": [1.5]}, "none": {1: "x"}}
    assert all(type(v) is dict for v in loaded.values())


def test_defaultdict_factories_stay_harmless(tmp_path):
    """A factory other than a builtin type is refused; the admitted builtin names cannot be called."""
    import os
    from collections import defaultdict

    with pytest.raises(CosimError, match=r"posix\.getcwd|os\.getcwd"):
        load_plain(_write(tmp_path, defaultdict(os.getcwd)))
    with pytest.raises(CosimError, match="corrupt pickle"):
        load_plain(_write(tmp_path, Pickled(int, ("5",))))  # builtins.int called through REDUCE
    with pytest.raises(CosimError, match="default factory"):
        load_plain(_write(tmp_path, Pickled(defaultdict, (7,))))
