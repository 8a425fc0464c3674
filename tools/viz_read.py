"""Reading a Rerun recording back (rerun-sdk's ``RrdReader``): its entities' record batches and its
default blueprint — what the tests and the screenshot tool check a recording by."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import rerun.blueprint as rrb


# --- reading back ------------------------------------------------------------------------------------
def read_recording(path: str | Path) -> dict[str, list]:
    """entity path → list of its chunks' record batches, via rerun-sdk's RrdReader."""
    from rerun.chunk import RrdReader

    out = defaultdict(list)
    for chunk in RrdReader(str(path)).stream():
        out[chunk.entity_path].append(chunk.to_record_batch())
    return dict(out)


def read_blueprint(path: str | Path) -> dict:
    """The default blueprint: ``{"views": [{kind, name, origin, contents[, slice, bounds, eye, look]}], "containers": [kind],
    "timeline": str | None}``; container kinds are Horizontal, Vertical, Grid or Tabs (a tab hides views).

    ``slice`` (tensor views): ``{"width": dim, "height": dim}``, the dimensions shown across and down.
    """
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    stores = reader.blueprints()
    views: dict[str, dict] = defaultdict(dict)
    containers: dict[str, str] = {}
    timeline = None
    for chunk in reader.stream(store=stores[0]) if stores else ():
        ent, rb = chunk.entity_path, chunk.to_record_batch()
        if ent.startswith("/container/") and "ContainerBlueprint:container_kind" in rb.schema.names:
            kind = rb.column("ContainerBlueprint:container_kind").to_pylist()[-1][0]
            containers[ent] = rrb.components.ContainerKind(kind).name
        if ent == "/time_panel" and "TimePanelBlueprint:timeline" in rb.schema.names:
            timeline = rb.column("TimePanelBlueprint:timeline").to_pylist()[-1][0]
        if not ent.startswith("/view/"):
            continue
        view = views[ent.split("/")[2]]
        for axis in ("width", "height"):  # which tensor dimension runs across / down
            col = f"TensorSliceSelection:{axis}"
            if col in rb.schema.names:
                view.setdefault("slice", {})[axis] = rb.column(col).to_pylist()[-1][0]["dimension"]
        for col, name in _VIEW_FIELDS.items():
            vals = [v for v in rb.column(col).to_pylist() if v] if col in rb.schema.names else []
            if vals:
                view[name] = vals[-1] if name == "contents" else vals[-1][0]
    return {"views": list(views.values()), "containers": list(containers.values()), "timeline": timeline}


_VIEW_FIELDS = {
    "ViewBlueprint:class_identifier": "kind",
    "ViewBlueprint:display_name": "name",
    "ViewBlueprint:space_origin": "origin",
    "ViewContents:query": "contents",
    "VisualBounds2D:range": "bounds",  # 2-D views: [[x0, x1], [y0, y1]]
    "EyeControls3D:position": "eye",  # 3-D views: the camera
    "EyeControls3D:look_target": "look",
}


def columns(batches: list) -> set[str]:
    """Every column name (components and timelines) an entity's chunks carry."""
    return {n for rb in batches for n in rb.schema.names}


def frames(batches: list) -> set[str]:
    """The coordinate frames an entity is placed in (its ``CoordinateFrame`` values)."""
    out = set()
    for rb in batches:
        if "CoordinateFrame:frame" in rb.schema.names:
            out |= {v[0] for v in rb.column("CoordinateFrame:frame").to_pylist() if v}
    return out


def sequence_range(batches: list, timeline: str) -> tuple[int, int] | None:
    """(first, last) value of ``timeline`` over an entity's rows; None if it is not on that timeline."""
    vals = [v for rb in batches if timeline in rb.schema.names for v in rb.column(timeline).to_pylist()]
    return (min(vals), max(vals)) if vals else None


def tensor_values(batches: list) -> list[np.ndarray]:
    """Every tensor logged to one entity, in row order, as arrays of their logged shapes."""
    out = []
    for rb in batches:
        col = [c for c in rb.schema.names if c.endswith("Tensor:data")]
        for row in rb.column(col[0]).to_pylist() if col else []:
            for t in row or []:
                out.append(np.asarray(t["buffer"], dtype=float).reshape(t["shape"]))
    return out


def depth_images(batches: list) -> list[tuple[np.ndarray, tuple[float, float]]]:
    """Every float32 depth image logged to one entity, in row order: (values (H, W), depth range)."""
    out = []
    for rb in batches:
        if "DepthImage:buffer" not in rb.schema.names:
            continue
        rows = zip(rb.column("DepthImage:buffer").to_pylist(), rb.column("DepthImage:format").to_pylist(),
                   rb.column("DepthImage:depth_range").to_pylist())
        for buf, fmt, rng in rows:
            if buf:
                f = fmt[0]
                values = np.frombuffer(bytes(buf[0]), dtype=np.float32).reshape(f["height"], f["width"])
                out.append((values, tuple(rng[0])))
    return out


def labels(batches: list) -> list[str]:
    """The text labels of an entity's newest row of points."""
    rows = [r for rb in batches if "Points2D:labels" in rb.schema.names for r in rb.column("Points2D:labels").to_pylist()]
    return list(rows[-1]) if rows else []
