"""The built-in road layouts of ``networks/`` (SUMO plain XML), built with netconvert and cached.

A left-hand variant is the mirror image (y -> -y) of the right-hand layout built with ``--lefthand``: lane indices,
connections and turn directions then mirror exactly, so the same plain XML serves both.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from defusedxml import ElementTree

from cosim.errors import CosimError
from cosim.fileio import atomic_folder, cache_root
from cosim.sumo.network import run_netconvert

LAYOUTS = ("straight3", "onramp", "intersection", "arterial", "signal")
LAYOUT_FLAGS = ("--offset.disable-normalization", "true", "--precision", "3", "--no-turnarounds", "true",
                # one protected green per approach: every stop is then explained by a signal or a leader (yielding
                # to oncoming traffic is outside car following, so fits could not explain it)
                "--tls.cycle.time", "60", "--tls.layout", "incoming",
                "--junctions.corner-detail", "20", "--junctions.limit-turn-speed", "2.5", "--no-warnings", "true")


def networks_dir() -> Path:
    """The repository's ``networks/`` folder (the package is installed from the source tree)."""
    return Path(__file__).resolve().parents[2] / "networks"


def _mirror_shape(text: str) -> str:
    return " ".join(f"{p.split(',')[0]},{-float(p.split(',')[1]):.3f}" for p in text.split())


def _mirrored_xml(path: Path) -> bytes:
    root = ElementTree.parse(path).getroot()
    for elem in root.iter():
        if "y" in elem.attrib:
            elem.set("y", f"{-float(elem.get('y')):.3f}")
        if "shape" in elem.attrib:
            elem.set("shape", _mirror_shape(elem.get("shape")))
    import xml.etree.ElementTree as StdTree  # serialising only; parsing went through defusedxml

    return StdTree.tostring(root, encoding="utf-8")


def build_layout(name: str, lefthand: bool = False, source_dir: Path | None = None) -> Path:
    """Path of the built .net.xml of layout ``name`` (``networks/<name>.{nod,edg,con,tll}.xml``)."""
    src = source_dir or networks_dir()
    parts = {kind: src / f"{name}.{kind}.xml" for kind in ("nod", "edg", "con", "tll")}
    if not parts["nod"].is_file() or not parts["edg"].is_file():
        raise CosimError(f"unknown layout {name!r} (expected one of {', '.join(LAYOUTS)})", src)
    texts = {k: (_mirrored_xml(p) if lefthand and k in ("nod", "edg", "con") else p.read_bytes())
             for k, p in parts.items() if p.is_file()}
    flags = [*LAYOUT_FLAGS, "--lefthand", "true" if lefthand else "false"]
    digest = hashlib.sha256(b"\0".join([*texts.values(), " ".join(flags).encode()])).hexdigest()[:20]
    folder = cache_root() / "layouts" / f"{name}{'-lh' if lefthand else ''}-{digest}"
    net = folder / f"{name}.net.xml"
    if net.is_file():
        return net
    with atomic_folder(folder, keep_existing=True) as tmp:
        args = []
        for kind, flag in (("nod", "-n"), ("edg", "-e"), ("con", "-x"), ("tll", "--tllogic-files")):
            if kind in texts:
                (tmp / f"{name}.{kind}.xml").write_bytes(texts[kind])
                args += [flag, str(tmp / f"{name}.{kind}.xml")]
        run_netconvert([*args, "-o", str(tmp / net.name), *flags], parts["edg"])
    return net
