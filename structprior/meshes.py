"""Which mesh and texture files a loader may open, for an untrusted URDF (issue 10, class 1).

Mesh ``filename`` attributes are untrusted: a viewer or simulator that opens them reads any file
they name. :func:`mesh_safe_urdf` gives loaders a copy of the URDF in which only regular mesh files
inside the URDF's folder or its package folders remain (one warning line names the rest).
"""

from __future__ import annotations

import contextlib
import stat
import sys
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from lxml import etree

from structprior.errors import printable
from structprior.files import _kind
from structprior.urdf import check_urdf_xml, read_urdf_bytes

MESH_SUFFIXES = (".stl", ".obj", ".dae", ".glb", ".gltf", ".ply")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
MAX_MESH_BYTES = 64 * 2**20  # the largest mesh in example-robot-data is 29 MB
MAX_MESHES_TOTAL = 512 * 2**20  # over all references of one URDF


@dataclass(frozen=True)
class Skipped:
    """A mesh or texture reference left out, and why."""

    filename: str
    reason: str


def _package_roots(uris: Iterable[str], package_dirs: Iterable[Path]) -> dict[str, Path]:
    """PKG → its folder, for each ``package://PKG/...`` that one of ``package_dirs`` holds (first wins)."""
    roots: dict[str, Path] = {}
    dirs = [Path(d) for d in package_dirs]
    for uri in uris:
        if not uri.startswith("package://"):
            continue
        pkg = uri[len("package://") :].split("/", 1)[0]
        if pkg in roots or pkg in ("", ".", ".."):
            continue
        hit = next((d / pkg for d in dirs if (d / pkg).is_dir()), None)
        if hit is not None:
            roots[pkg] = hit.resolve()
    return roots


def _target(uri: str, here: Path, roots: dict[str, Path]) -> tuple[Path | None, str]:
    """The path ``uri`` names (not yet resolved), or None and why it names none we may open."""
    if uri.startswith("package://"):
        pkg, _, rel = uri[len("package://") :].partition("/")
        if pkg in ("", ".", ".."):
            return None, f"'{pkg}' is not a package name"
        if pkg not in roots:
            return None, f"package '{pkg}' is in none of the robot's package folders"
        return roots[pkg] / rel, ""
    if uri.startswith("file://"):
        uri = uri[len("file://") :]
        if not uri.startswith("/"):
            return None, "only file:///absolute/path URIs are supported"
    elif "://" in uri:
        return None, f"URI scheme '{uri.split('://', 1)[0]}' is not supported"
    return here / uri, ""


def _inside(path: Path, roots: Iterable[Path]) -> bool:
    return any(path == r or r in path.parents for r in roots)


def _check_file(path: Path, suffixes: tuple[str, ...], allowed: list[Path]) -> tuple[Path | None, int, str]:
    """(resolved path, size, "") of a file a loader may open, else (None, 0, why not)."""
    real = path.resolve()  # symlinks followed: a link pointing out of the tree counts as outside
    if not _inside(real, allowed):
        return None, 0, "outside the URDF's folder and its package folders"
    if path.suffix.lower() not in suffixes or real.suffix.lower() not in (path.suffix.lower(), ""):
        return None, 0, f"not a {'/'.join(s[1:] for s in suffixes)} file"
    try:
        st = real.stat()
    except OSError:
        return None, 0, "not found"
    if not stat.S_ISREG(st.st_mode):
        return None, 0, f"{_kind(st.st_mode)}, not a regular file"
    if st.st_size > MAX_MESH_BYTES:
        return None, 0, f"larger than {MAX_MESH_BYTES // 2**20} MiB"
    # the loaders pick the format by suffix: keep the link's name when its target has none (blob caches)
    return (real if real.suffix else path.absolute()), st.st_size, ""


def sanitise_meshes(
    urdf: str | Path, package_dirs: Iterable[Path] = (), *, visual_only: bool = False
) -> tuple[bytes, list[Skipped]]:
    """The URDF with every mesh/texture it may not read removed, the others as absolute paths.

    Rule (issue 10, class 1): a ``<mesh filename>`` or ``<texture filename>`` stays only when it names a
    regular file with a mesh (image) suffix, at most ``MAX_MESH_BYTES``, whose real path (symlinks
    resolved) lies inside the URDF's folder or the folder of a package it names
    (``package://PKG/...`` → ``DIR/PKG`` for the first ``DIR`` in ``package_dirs`` holding ``PKG``).
    A skipped mesh takes its ``<visual>``/``<collision>`` with it. ``visual_only`` drops every
    ``<collision>`` first (a viewer shows the visual model only).
    """
    urdf = Path(urdf)
    root = check_urdf_xml(read_urdf_bytes(urdf), str(urdf))
    if visual_only:
        for el in list(root.iter("collision")):
            el.getparent().remove(el)
    here = urdf.absolute().parent
    refs = [el for el in root.iter("mesh", "texture") if el.get("filename") is not None]
    roots = _package_roots((el.get("filename").strip() for el in refs), package_dirs)
    allowed = [here.resolve(), *roots.values()]
    skipped, total = [], 0
    for el in refs:
        uri = el.get("filename").strip()
        path, why = _target(uri, here, roots)
        size = 0
        if path is not None:
            path, size, why = _check_file(path, MESH_SUFFIXES if el.tag == "mesh" else IMAGE_SUFFIXES, allowed)
        if path is not None and total + size > MAX_MESHES_TOTAL:
            path, why = None, f"the URDF's meshes together exceed {MAX_MESHES_TOTAL // 2**20} MiB"
        if path is None:
            skipped.append(Skipped(uri, why))
            _drop(el)
        else:
            total += size
            el.set("filename", str(path))
    return etree.tostring(root, xml_declaration=True, encoding="utf-8"), skipped


def _drop(el: etree._Element) -> None:
    """Remove a mesh with the <visual>/<collision> holding it (a geometry needs a shape), or a texture."""
    if el.tag == "mesh":
        holder = next((a for a in el.iterancestors() if a.tag in ("visual", "collision")), el)
    else:
        holder = el
    if holder.getparent() is not None:
        holder.getparent().remove(holder)


def skipped_warning(urdf: str | Path, skipped: list[Skipped]) -> str:
    """One warning line naming the skipped files and the rule (untrusted names escaped)."""
    listed = "; ".join(f"{s.filename} ({s.reason})" for s in skipped)
    return printable(
        f"structprior: warning: {Path(urdf).name}: skipped {len(skipped)} mesh/texture file(s) it may not read: "
        f"{listed}. Only regular {', '.join(MESH_SUFFIXES)} files up to {MAX_MESH_BYTES // 2**20} MiB inside the "
        "URDF's folder or its package folders are read"
    )


@contextlib.contextmanager
def mesh_safe_urdf(
    urdf: str | Path, package_dirs: Iterable[Path] = (), *, copy_always: bool = True, visual_only: bool = False
) -> Iterator[Path]:
    """A URDF path a mesh-reading loader (Rerun, PyBullet) may open: a sanitised temporary copy.

    Prints one warning line on stderr when something was skipped. With ``copy_always=False`` a URDF
    with nothing to skip is yielded as is, so a loader sees exactly the file it always saw.
    """
    text, skipped = sanitise_meshes(urdf, package_dirs, visual_only=visual_only)
    if skipped:
        print(skipped_warning(urdf, skipped), file=sys.stderr)
    if not skipped and not copy_always:
        yield Path(urdf)
        return
    with tempfile.TemporaryDirectory(prefix="structprior-urdf-") as tmp:
        safe = Path(tmp) / Path(urdf).name
        safe.write_bytes(text)
        yield safe
