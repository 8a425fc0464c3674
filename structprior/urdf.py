"""Safe loading of an untrusted URDF: the XML, its kinematic model, and the mesh files it names.

A URDF is untrusted input. We parse it with an lxml parser that never resolves entities, never
loads a DTD and never touches the network, and refuse any document whose parsed tree carries a
DOCTYPE (URDFs have no use for one; a DOCTYPE is how XXE and entity-expansion bombs arrive) or an
XInclude. Only the re-serialised, DTD-free tree reaches yourdfpy (method §1.1).

The mesh files a URDF names are checked in :mod:`structprior.meshes`.
"""

from __future__ import annotations

import hashlib
import io
import math
from pathlib import Path

import yourdfpy
from lxml import etree

from structprior.errors import StructPriorError
from structprior.files import read_regular_bytes

MAX_URDF_BYTES = 50 * 1024 * 1024
JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")
MAX_XML_DEPTH = 256  # libxml2's limit without huge_tree; URDFs nest 5 deep
_DTD_REFUSED = (
    "{source} declares a DOCTYPE/entities, which URDFs never need; refusing it "
    "(external entities and entity expansion are not allowed): remove the <!DOCTYPE> block"
)
_XINCLUDE = ("http://www.w3.org/2001/XInclude", "http://www.w3.org/2003/XInclude")


def _safe_parser() -> etree.XMLParser:
    return etree.XMLParser(
        resolve_entities=False, load_dtd=False, no_network=True, huge_tree=False, dtd_validation=False
    )


def read_urdf_bytes(path: str | Path) -> bytes:
    """Read a URDF file; a missing, non-regular, unreadable or oversized file is a :class:`StructPriorError`."""
    return read_regular_bytes(path, "URDF file", "give a path to a .urdf file or a robot name", MAX_URDF_BYTES)


def _has_dtd(tree: etree._ElementTree) -> bool:
    info = tree.docinfo
    return bool(info.doctype) or info.internalDTD is not None or info.externalDTD is not None


class _Doctype(Exception):
    """Raised by :class:`_DoctypeSpy` to stop the parse at a DOCTYPE."""


class _DoctypeSpy:
    """Parser target whose only callback fires at a real DOCTYPE (one in a comment is no DOCTYPE)."""

    def doctype(self, *_):
        raise _Doctype

    def close(self) -> None:
        return None


def _declares_doctype(data: bytes) -> bool:
    """Whether the document's parse meets a DOCTYPE, before any entity in its body is expanded."""
    parser = etree.XMLParser(target=_DoctypeSpy(), resolve_entities=False, load_dtd=False, no_network=True)
    try:
        etree.parse(io.BytesIO(data), parser)
    except _Doctype:
        return True
    except etree.XMLSyntaxError:  # broken before any DOCTYPE: the real parse below reports it
        return False
    return False


def check_urdf_xml(data: bytes, source: str = "URDF") -> etree._Element:
    """Parse ``data`` safely and return the ``<robot>`` root element (method §1.1 input check).

    The DOCTYPE check is the parser's own (a DOCTYPE event, then the parsed tree's docinfo), so
    ``<!ENTITY`` inside a comment is fine while a real DOCTYPE is refused in any encoding, before
    the body is parsed (entity bombs never expand).
    """
    if _declares_doctype(data):
        raise StructPriorError(_DTD_REFUSED.format(source=source))
    try:
        tree = etree.parse(io.BytesIO(data), parser=_safe_parser())
    except etree.XMLSyntaxError as exc:
        if "depth" in (exc.msg or "").lower():
            raise StructPriorError(
                f"{source} is nested more than {MAX_XML_DEPTH} elements deep; a URDF nests about 5 deep: "
                "give a real URDF file"
            ) from None
        raise StructPriorError(f"{source} is not well-formed XML ({exc.msg}); give a URDF file") from None
    if _has_dtd(tree):
        raise StructPriorError(_DTD_REFUSED.format(source=source))
    root = tree.getroot()
    name = etree.QName(root)
    if name.localname != "robot":
        raise StructPriorError(f"{source} is XML but not a URDF: root element is <{name.localname}>, expected <robot>")
    if name.namespace:
        raise StructPriorError(
            f"{source}: <robot> is in XML namespace '{name.namespace}', so no URDF element in it is recognised; "
            "remove the xmlns attribute"
        )
    for el in root.iter(tag=etree.Element):
        if etree.QName(el).namespace in _XINCLUDE:
            raise StructPriorError(f"{source} uses XInclude, which URDFs never need; remove the <xi:include> elements")
    return root


# --- the kinematic model -------------------------------------------------------------------------
def _floats(el: etree._Element, attr: str, default: str, where: str) -> None:
    """Refuse an attribute that is not exactly three finite numbers (NaN would poison every transform)."""
    text = el.get(attr, default)
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise StructPriorError(f'{where} has {attr}="{text}"; give three finite numbers')


def _number(el: etree._Element, attr: str, where: str) -> None:
    """An optional numeric attribute, when present, is one finite number."""
    text = el.get(attr)
    if text is None:
        return
    try:
        ok = math.isfinite(float(text))
    except ValueError:
        ok = False
    if not ok:
        raise StructPriorError(f'{where} has {attr}="{text}"; give a finite number')


def _check_joint(j: etree._Element, source: str, links: set[str]) -> tuple[str, str, str]:
    """(name, parent, child) of a <joint>, after checking what yourdfpy would trip over."""
    name = j.get("name")
    if not name:
        raise StructPriorError(f"{source} has a <joint> without a name; give every joint a name attribute")
    ends = []
    for tag in ("parent", "child"):
        el = j.find(tag)
        link = None if el is None else el.get("link")
        if not link:
            raise StructPriorError(f"joint '{name}' has no <{tag} link=\"...\"/>; every joint names its {tag} link")
        if link not in links:
            raise StructPriorError(
                f"joint '{name}' names {tag} link '{link}', which is not declared; add <link name=\"{link}\"/>"
            )
        ends.append(link)
    jtype = j.get("type")
    if jtype not in JOINT_TYPES:
        raise StructPriorError(f"joint '{name}' has type '{jtype}'; URDF joint types are {', '.join(JOINT_TYPES)}")
    for origin in j.findall("origin"):
        _floats(origin, "xyz", "0 0 0", f"joint '{name}' <origin>")
        _floats(origin, "rpy", "0 0 0", f"joint '{name}' <origin>")
    for tag, attrs in (("limit", ("lower", "upper", "effort", "velocity")), ("mimic", ("multiplier", "offset"))):
        el = j.find(tag)
        for attr in attrs if el is not None else ():
            _number(el, attr, f"joint '{name}' <{tag}>")
    axis = j.find("axis")
    if axis is not None and j.get("type") != "fixed":
        _floats(axis, "xyz", "1 0 0", f"joint '{name}' <axis>")
        if all(float(v) == 0.0 for v in axis.get("xyz", "1 0 0").split()):
            raise StructPriorError(
                f"joint '{name}' has a zero <axis xyz=\"0 0 0\"/>; give the direction it moves along"
            )
    return name, ends[0], ends[1]


def _unique(names: list[str], what: str, source: str) -> None:
    seen: set[str] = set()
    for n in names:
        if n in seen:
            raise StructPriorError(f"{source} declares {what} '{n}' twice; {what} names must be unique")
        seen.add(n)


def check_model(root: etree._Element, source: str = "URDF") -> None:
    """The URDF's links and joints form a model yourdfpy and the chain walk can trust (method §1.1).

    Unique names, every joint with a declared parent and child, one parent per link, finite origins
    (links' too: yourdfpy turns every origin into a matrix) and non-zero joint axes. One pass, O(N).
    """
    link_names = [lk.get("name") for lk in root.findall("link")]
    if any(not n for n in link_names):
        raise StructPriorError(f"{source} has a <link> without a name; give every link a name attribute")
    _unique(link_names, "link", source)
    links = set(link_names)
    joints = [_check_joint(j, source, links) for j in root.findall("joint")]
    _unique([j[0] for j in joints], "joint", source)
    parent_of: dict[str, str] = {}
    for name, parent, child in joints:
        if parent == child:
            raise StructPriorError(f"joint '{name}' has link '{child}' as both parent and child; "
                                   "a URDF is a tree: a joint connects two different links")  # fmt: skip
        if child in parent_of:
            raise StructPriorError(
                f"link '{child}' has two parents (joints '{parent_of[child]}' and '{name}'); "
                "a URDF is a tree: each link is the child of one joint"
            )
        parent_of[child] = name
    _check_acyclic({child: parent for _, parent, child in joints}, source)
    for origin in root.iterfind("link//origin"):
        _floats(origin, "xyz", "0 0 0", "a link <origin>")
        _floats(origin, "rpy", "0 0 0", "a link <origin>")


def _check_acyclic(parent_link: dict[str, str], source: str) -> None:
    """No loop of joints (A → B → A): with one parent per link, every walk up must reach a root. O(N):
    each link is walked once."""
    settled: set[str] = set()
    for start in parent_link:
        path, on_path, link = [], set(), start
        while link in parent_link and link not in settled:
            if link in on_path:
                raise StructPriorError(f"{source}: links {' → '.join(path[path.index(link):] + [link])} form a cycle; "
                                       "a URDF is a tree")  # fmt: skip
            path.append(link)
            on_path.add(link)
            link = parent_link[link]
        settled.update(path)


def load_urdf(path: str | Path) -> tuple[yourdfpy.URDF, str]:
    """Load ``path`` as a yourdfpy URDF (kinematics only: no meshes, no scene graph) with its sha256.

    No scene graph: yourdfpy's costs O(N²) per transform query; :mod:`structprior.chain` composes
    the transforms itself in one pass.
    """
    data = read_urdf_bytes(path)
    root = check_urdf_xml(data, source=str(path))
    check_model(root, source=str(path))
    try:
        urdf = yourdfpy.URDF.load(
            io.BytesIO(etree.tostring(root)),
            build_scene_graph=False,
            load_meshes=False,
            load_collision_meshes=False,
        )
    except Exception as exc:  # yourdfpy raises many types on malformed models
        raise StructPriorError(f"{path} is not a valid URDF: {exc}".splitlines()[0]) from None
    return urdf, hashlib.sha256(data).hexdigest()
