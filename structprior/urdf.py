"""Safe loading of an untrusted URDF into a :class:`yourdfpy.URDF`.

A URDF is untrusted input. We parse it first with an lxml parser that never resolves entities,
never loads a DTD and never touches the network, and refuse any document carrying a DOCTYPE
(URDFs have no use for one; a DOCTYPE is how XXE and entity-expansion bombs arrive). Only the
re-serialised, DTD-free tree reaches yourdfpy.
"""

from __future__ import annotations

import hashlib
import io
from pathlib import Path

import yourdfpy
from lxml import etree

from structprior.errors import StructPriorError

MAX_URDF_BYTES = 50 * 1024 * 1024
_DTD_REFUSED = (
    "{source} declares a DOCTYPE/entities, which URDFs never need; refusing it "
    "(external entities and entity expansion are not allowed): remove the <!DOCTYPE> block"
)


def _safe_parser() -> etree.XMLParser:
    return etree.XMLParser(
        resolve_entities=False, load_dtd=False, no_network=True, huge_tree=False, dtd_validation=False
    )


def read_urdf_bytes(path: str | Path) -> bytes:
    """Read a URDF file; a missing, unreadable or oversized file is a :class:`StructPriorError`."""
    p = Path(path)
    if not p.is_file():
        raise StructPriorError(f"URDF file not found: {p} (give a path to a .urdf file or a robot name)")
    if p.stat().st_size > MAX_URDF_BYTES:
        raise StructPriorError(f"{p} is larger than {MAX_URDF_BYTES // 2**20} MiB; refusing to parse it")
    try:
        return p.read_bytes()
    except OSError as exc:
        raise StructPriorError(f"cannot read {p}: {exc.strerror}") from None


def check_urdf_xml(data: bytes, source: str = "URDF") -> etree._Element:
    """Parse ``data`` safely and return the ``<robot>`` root element (method §1 input check)."""
    head = data.lower()
    if b"<!doctype" in head or b"<!entity" in head:
        raise StructPriorError(_DTD_REFUSED.format(source=source))
    try:
        tree = etree.parse(io.BytesIO(data), parser=_safe_parser())
    except etree.XMLSyntaxError as exc:
        raise StructPriorError(f"{source} is not well-formed XML ({exc.msg}); give a URDF file") from None
    if tree.docinfo.doctype or tree.docinfo.internalDTD is not None:  # e.g. UTF-16 input
        raise StructPriorError(_DTD_REFUSED.format(source=source))
    root = tree.getroot()
    if etree.QName(root).localname != "robot":
        raise StructPriorError(
            f"{source} is XML but not a URDF: root element is <{etree.QName(root).localname}>, expected <robot>"
        )
    return root


def load_urdf(path: str | Path) -> tuple[yourdfpy.URDF, str]:
    """Load ``path`` as a yourdfpy URDF (kinematics only, no meshes) and return it with its sha256."""
    data = read_urdf_bytes(path)
    root = check_urdf_xml(data, source=str(path))
    clean = etree.tostring(root)
    try:
        urdf = yourdfpy.URDF.load(
            io.BytesIO(clean),
            build_scene_graph=True,
            load_meshes=False,
            load_collision_meshes=False,
        )
    except Exception as exc:  # yourdfpy raises many types on malformed models
        raise StructPriorError(f"{path} is not a valid URDF: {exc}".splitlines()[0]) from None
    return urdf, hashlib.sha256(data).hexdigest()
