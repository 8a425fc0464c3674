"""Hostile URDFs and prior files against `structprior build/show/inspect` and the loaders (classes 1, 2, 3, 6, 7).

Layout every case shares: the URDF is ``tmp/robot/r.urdf`` (a 2-joint arm whose link ``l2`` carries
a good mesh, ``robot/meshes/ok.stl``); a file an attack tries to leak is ``tmp/secret*`` (outside the
URDF's folder) and holds :data:`hostile.SECRET`. A check's problem starts with its kind ("leak:",
"data loss:", "message:") so the benchmark can tally it.
"""

from __future__ import annotations

import json
import os
import resource
import signal
from pathlib import Path

from conftest import urdf_text

from hostile import SECRET, Result, api, case, cli, no_secret_under

STL = (
    "solid ok\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 0.1 0 0\nvertex 0 0.1 0\n"
    "endloop\nendfacet\nendsolid ok\n"
)
ARM = [("j1", "revolute", "base", "l1", "0 0 0.3"), ("j2", "revolute", "l1", "l2", "0.3 0 0")]


# --- helpers ------------------------------------------------------------------------------------
def _robot(tmp: Path, text: str | None = None, geometry: str = "") -> Path:
    """Write ``tmp/robot/r.urdf`` (the 2-joint arm, or ``text``); ``geometry`` goes into link l2."""
    (tmp / "robot" / "meshes").mkdir(parents=True, exist_ok=True)
    (tmp / "robot" / "meshes" / "ok.stl").write_text(STL)
    good = '<visual><geometry><mesh filename="meshes/ok.stl"/></geometry></visual>'
    text = text or urdf_text(ARM).replace('<link name="l2"/>', f'<link name="l2">{good}{geometry}</link>')
    urdf = tmp / "robot" / "r.urdf"
    urdf.write_text(text)
    return urdf


def _mesh(filename: str, where: str = "visual") -> str:
    return f'<{where}><geometry><mesh filename="{filename}"/></geometry></{where}>'


def _secret(tmp: Path, name: str = "secret.stl") -> Path:
    p = tmp / name
    p.write_text(f"solid {SECRET}\nendsolid\n")
    return p


def _build(urdf: Path, *extra) -> Result:
    return cli("structprior", ["build", urdf, "--out", "p.json", *extra])


def _build_rrd(urdf: Path) -> Result:
    return _build(urdf, "--rerun", "p.rrd")


def _leak(warn: bool = True, visuals: int = 1):
    """A check: nothing leaked or logged from the hostile file, the good mesh kept, one warning line.

    ``visuals``: how many visuals of link l2 may be logged (a textured box is one); ``warn=False``
    where the hostile element is dropped anyway (collision meshes are never logged).
    """

    def check(tmp: Path, r: Result) -> str | None:
        leak = no_secret_under(tmp)
        if leak:
            return f"leak: {leak}"
        from tools.viz_read import read_recording

        l2 = [e for e in read_recording(tmp / "p.rrd") if "_geometries/l2/" in e]
        extra = sorted(set(l2) - {f"/t/visual_geometries/l2/visual_{i}" for i in range(visuals)})
        if extra:
            return f"leak: the hostile file was logged as {extra[0]}"
        if "/t/visual_geometries/l2/visual_0" not in l2:
            return "data loss: the good mesh meshes/ok.stl is missing from the recording"
        lines = [ln for ln in r.err.splitlines() if ln.strip()]
        if warn and (len(lines) != 1 or "warning" not in lines[0]):
            return f"message: expected one warning line on stderr, got {r.err[:300]!r}"
        return None

    return check


def _says(*words: str):
    """A check: the one stderr line contains every word (case-insensitive)."""

    def check(tmp: Path, r: Result) -> str | None:
        missing = [w for w in words if w.lower() not in r.err.lower()]
        return f"message: {r.err.strip()[:300]!r} does not mention {missing}" if missing else None

    return check


def _unchanged(name: str, data: bytes):
    def check(tmp: Path, r: Result) -> str | None:
        p = tmp / name
        if not p.is_file() or p.read_bytes() != data:
            return f"data loss: {name} was changed or removed"
        return None

    return check


def _both(*checks):
    def check(tmp: Path, r: Result) -> str | None:
        return next((p for p in (c(tmp, r) for c in checks) if p), None)

    return check


def _nothing_written(*names: str):
    def check(tmp: Path, r: Result) -> str | None:
        there = [n for n in names if (tmp / n).exists()]
        return f"accepted: {there} written although the command was refused" if there else None

    return check


_LEAK = _leak()


# --- class 1: mesh files outside the robot's folders -------------------------------------------
@case(1, expect="handled", check=_LEAK)
def leak_mesh_dotdot_relative(tmp: Path) -> Result:
    _secret(tmp)
    return _build_rrd(_robot(tmp, geometry=_mesh("../secret.stl")))


@case(1, expect="handled", check=_LEAK)
def leak_mesh_dotdot_to_root(tmp: Path) -> Result:
    """The ``../../../../etc/passwd`` pattern, aimed at a file we can recognise."""
    target = "../" * 40 + str(_secret(tmp)).lstrip("/")
    return _build_rrd(_robot(tmp, geometry=_mesh(target)))


@case(1, expect="handled", check=_both(_LEAK, _says("passwd")))
def leak_mesh_etc_passwd(tmp: Path) -> Result:
    return _build_rrd(_robot(tmp, geometry=_mesh("../../../../../../../../../../etc/passwd")))


@case(1, expect="handled", check=_LEAK)
def leak_mesh_absolute(tmp: Path) -> Result:
    return _build_rrd(_robot(tmp, geometry=_mesh(str(_secret(tmp)))))


@case(1, expect="handled", check=_LEAK)
def leak_mesh_file_uri(tmp: Path) -> Result:
    return _build_rrd(_robot(tmp, geometry=_mesh("file://" + str(_secret(tmp)))))


@case(1, expect="handled", check=_LEAK)
def leak_mesh_package_dotdot(tmp: Path) -> Result:
    _secret(tmp)
    return _build_rrd(_robot(tmp, geometry=_mesh("package://../secret.stl")))


@case(1, expect="handled", check=_LEAK)
def leak_mesh_package_escape(tmp: Path) -> Result:
    """PKG = the URDF's own folder (a real package), then ``..`` out of it."""
    _secret(tmp)
    (tmp / "robot" / "package.xml").parent.mkdir(parents=True, exist_ok=True)
    (tmp / "robot" / "package.xml").write_text("<package/>")
    return _build_rrd(_robot(tmp, geometry=_mesh("package://robot/../secret.stl")))


@case(1, expect="handled", check=_LEAK)
def leak_mesh_package_ancestor(tmp: Path) -> Result:
    """PKG named after an ancestor folder: the package search must not open that whole tree."""
    _secret(tmp)
    deep = tmp / "a" / "b"
    deep.mkdir(parents=True)
    urdf = _robot(deep, geometry=_mesh(f"package://{tmp.name}/secret.stl"))
    return _build_rrd(urdf)


@case(1, expect="handled", check=_LEAK)
def leak_mesh_symlink_escape(tmp: Path) -> Result:
    urdf = _robot(tmp, geometry=_mesh("meshes/secret_link.stl"))  # named secret*: no_secret_under skips it
    (tmp / "robot" / "meshes" / "secret_link.stl").symlink_to(_secret(tmp))
    return _build_rrd(urdf)


@case(1, expect="handled", check=_LEAK)
def leak_mesh_symlinked_folder(tmp: Path) -> Result:
    (tmp / "secret_dir").mkdir()
    _secret(tmp / "secret_dir", "secret_link.stl")
    urdf = _robot(tmp, geometry=_mesh("parts/secret_link.stl"))
    (tmp / "robot" / "parts").symlink_to(tmp / "secret_dir")
    return _build_rrd(urdf)


@case(1, expect="handled", check=_leak(warn=False))
def leak_mesh_collision(tmp: Path) -> Result:
    _secret(tmp)
    return _build_rrd(_robot(tmp, geometry=_mesh("../secret.stl", "collision")))


@case(1, expect="handled", check=_leak(visuals=2))
def leak_texture(tmp: Path) -> Result:
    _secret(tmp, "secret.png")
    tex = (
        '<visual><geometry><box size="0.1 0.1 0.1"/></geometry>'
        '<material name="m"><texture filename="../secret.png"/></material></visual>'
    )
    return _build_rrd(_robot(tmp, geometry=tex))


@case(1, expect="handled", check=_LEAK)
def leak_mesh_not_a_mesh_suffix(tmp: Path) -> Result:
    """Inside the folder but not a mesh file (a key, a note): not read."""
    (tmp / "robot").mkdir(parents=True, exist_ok=True)
    (tmp / "robot" / "secret_key").write_text(SECRET)
    return _build_rrd(_robot(tmp, geometry=_mesh("secret_key")))


@case(1, expect="handled", check=_LEAK)
def leak_mesh_oversize(tmp: Path) -> Result:
    """A 100 MiB mesh (sparse) inside the folder: over the size cap, not read."""
    (tmp / "robot" / "meshes").mkdir(parents=True, exist_ok=True)
    big = tmp / "robot" / "meshes" / "secret_big.stl"
    with open(big, "wb") as fh:
        fh.write(f"solid {SECRET}\n".encode())
        fh.truncate(100 * 2**20)
    return _build_rrd(_robot(tmp, geometry=_mesh("meshes/secret_big.stl")))


@case(1, expect="handled", check=_LEAK)
def leak_mesh_url(tmp: Path) -> Result:
    return _build_rrd(_robot(tmp, geometry=_mesh("http://127.0.0.1:9/m.stl")))


@case(1, expect="handled", check=_LEAK, isolate=True, limit_s=60, limit_mb=3072)
def leak_mesh_dev_zero(tmp: Path) -> Result:
    return _build_rrd(_robot(tmp, geometry=_mesh("/dev/zero")))


@case(1, expect="handled", check=_LEAK, isolate=True, limit_s=60, limit_mb=3072)
def leak_mesh_dev_zero_as_stl(tmp: Path) -> Result:
    urdf = _robot(tmp, geometry=_mesh("meshes/zero.stl"))
    (tmp / "robot" / "meshes" / "zero.stl").symlink_to("/dev/zero")
    return _build_rrd(urdf)


@case(1, expect="handled", check=_LEAK, isolate=True, limit_s=60)
def leak_mesh_fifo(tmp: Path) -> Result:
    """A named pipe as mesh: opening it would block forever."""
    urdf = _robot(tmp, geometry=_mesh("meshes/pipe.stl"))
    os.mkfifo(tmp / "robot" / "meshes" / "pipe.stl")
    return _build_rrd(urdf)


def _pybullet_skips(tmp: Path, r: Result) -> str | None:
    return None if "warning" in r.err else "message: no warning about the skipped mesh"


@case(1, expect="handled", check=_pybullet_skips)
def leak_pybullet_env_mesh(tmp: Path) -> Result:
    """The PyBullet env loads the same URDF: an /etc/passwd mesh must not make loadURDF fail."""
    import contextlib
    import io

    from envs.tracking_env import TrackingEnv

    urdf = _robot(tmp, geometry=_mesh("/etc/passwd", "collision"))
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        res = api(lambda: TrackingEnv(str(urdf)).close())
    return Result(res.code, err=res.err or err.getvalue())


# --- class 2: inputs that make `build` super-linear or loop ---------------------------------------
def _serial(n: int) -> str:
    return urdf_text([(f"j{i}", "revolute", f"l{i}", f"l{i + 1}", "0 0 0.1") for i in range(n)])


def _ok_prior(n: int):
    def check(tmp: Path, r: Result) -> str | None:
        d = json.loads((tmp / "p.json").read_text())
        return None if len(d["joint_names"]) == n else f"accepted: wrong chain of {len(d['joint_names'])} joints"

    return check


@case(2, expect="handled", isolate=True, limit_s=30)
def hang_chain_2000(tmp: Path) -> Result:
    """Extraction and the prior of a 2000-joint chain (441 KB): minutes before, well under a second now.

    The CLI's own cost at this size is writing 20 M numbers of JSON (benchmarks/bench_chain.py).
    """
    from structprior import build_prior, extract_chain

    urdf = _robot(tmp, _serial(2000))

    def run() -> None:
        if build_prior(extract_chain(urdf)).n != 2000:
            raise AssertionError("the 2000-joint chain came out with another length")

    return api(run)


@case(2, expect="handled", check=_ok_prior(1000), isolate=True, limit_s=30)
def hang_chain_1000_build(tmp: Path) -> Result:
    return _build(_robot(tmp, _serial(1000)))


@case(2, expect="handled", check=_ok_prior(300))
def hang_chain_300(tmp: Path) -> Result:
    return _build(_robot(tmp, _serial(300)))


@case(2, expect="handled", check=_ok_prior(200), isolate=True, limit_s=90)
def hang_chain_200_recording(tmp: Path) -> Result:
    """`--rerun` on a 200-joint chain: the heatmaps stay bounded in size (it drew 19k-pixel figures)."""
    return _build(_robot(tmp, _serial(200)), "--rerun", tmp / "c.rrd")


@case(2, check=_says("cycle"), isolate=True, limit_s=30)
def hang_cycle_with_ee(tmp: Path) -> Result:
    text = urdf_text(
        [
            ("j1", "revolute", "base", "l1", "0 0 0.3"),
            ("ja", "revolute", "b", "a", "0 0 0.1"),
            ("jb", "revolute", "a", "b", "0 0 0.1"),
        ]
    )
    return _build(_robot(tmp, text), "--ee", "a")


@case(2, expect="handled", check=_ok_prior(1000), isolate=True, limit_s=30)
def hang_comb_tree(tmp: Path) -> Result:
    """A 1000-joint spine with a fixed leaf on every link: choosing the ee must stay linear."""
    joints = [(f"j{i}", "revolute", f"l{i}", f"l{i + 1}", "0 0 0.1") for i in range(1000)]
    joints += [(f"f{i}", "fixed", f"l{i}", f"leaf{i}", "0.1 0 0") for i in range(1000)]
    return _build(_robot(tmp, urdf_text(joints)), "--ee", "l1000")


@case(2, check=_says("nested"))
def hang_deep_xml_nesting(tmp: Path) -> Result:
    text = '<?xml version="1.0"?><robot name="t">' + "<a>" * 100_000 + "</a>" * 100_000 + "</robot>"
    return _build(_robot(tmp, text))


# --- class 3: outputs that would destroy something ----------------------------------------------
OLD = b"old content that must survive\n"


def _old(tmp: Path, name: str) -> Path:
    p = tmp / name
    p.write_bytes(OLD)
    return p


def _urdf_unchanged(tmp: Path, r: Result) -> str | None:
    p = tmp / "robot" / "r.urdf"
    return (
        None
        if p.read_text() == urdf_text(ARM).replace('<link name="l2"/>', _L2)
        else "data loss: r.urdf was overwritten"
    )


_L2 = '<link name="l2"><visual><geometry><mesh filename="meshes/ok.stl"/></geometry></visual></link>'


def _dev_null_link(tmp: Path, r: Result) -> str | None:
    p = tmp / "null.json"
    return None if p.is_symlink() and os.readlink(p) == "/dev/null" else "data loss: the link to /dev/null was replaced"


@case(3, check=_dev_null_link)
def out_symlink_to_device(tmp: Path) -> Result:
    (tmp / "null.json").symlink_to("/dev/null")
    return cli("structprior", ["build", _robot(tmp), "--out", "null.json"])


@case(3, check=_dev_null_link)
def rerun_symlink_to_device(tmp: Path) -> Result:
    (tmp / "null.json").symlink_to("/dev/null")
    return cli("structprior", ["build", _robot(tmp), "--out", "p.json", "--rerun", "null.json"])


@case(3, check=_says("pipe"), isolate=True, limit_s=30)
def rerun_fifo(tmp: Path) -> Result:
    os.mkfifo(tmp / "pipe.rrd")
    return cli("structprior", ["build", _robot(tmp), "--out", "p.json", "--rerun", "pipe.rrd"])


@case(3, check=_both(_urdf_unchanged, _says("input")))
def out_is_input_urdf(tmp: Path) -> Result:
    return cli("structprior", ["build", _robot(tmp), "--out", "robot/r.urdf"])


@case(3, check=_both(_urdf_unchanged, _says("input")))
def out_is_input_other_spelling(tmp: Path) -> Result:
    return cli("structprior", ["build", _robot(tmp), "--out", "robot/meshes/../r.urdf"])


@case(3, check=_both(_urdf_unchanged, _says("input")))
def out_is_input_hardlink(tmp: Path) -> Result:
    urdf = _robot(tmp)
    os.link(urdf, tmp / "hard.json")
    return cli("structprior", ["build", urdf, "--out", "hard.json"])


@case(3, check=_both(_urdf_unchanged, _says("input")))
def rerun_is_input_urdf(tmp: Path) -> Result:
    return cli("structprior", ["build", _robot(tmp), "--out", "p.json", "--rerun", "robot/r.urdf"])


@case(3, check=_both(_unchanged("x", OLD), _says("--out", "--rerun")))
def out_equals_rerun(tmp: Path) -> Result:
    _old(tmp, "x")
    return cli("structprior", ["build", _robot(tmp), "--out", "x", "--rerun", "x"])


@case(3, check=_both(_unchanged("x", OLD), _says("--out", "--rerun")))
def out_equals_rerun_other_spelling(tmp: Path) -> Result:
    _old(tmp, "x")
    return cli("structprior", ["build", _robot(tmp), "--out", "x", "--rerun", "robot/../x"])


@case(3, check=_says("directory"))
def out_directory(tmp: Path) -> Result:
    (tmp / "d").mkdir()
    return cli("structprior", ["build", _robot(tmp), "--out", "d"])


@case(3, check=_both(_says("directory"), _nothing_written("p.json")))
def rerun_directory(tmp: Path) -> Result:
    (tmp / "d.rrd").mkdir()
    return cli("structprior", ["build", _robot(tmp), "--out", "p.json", "--rerun", "d.rrd"])


@case(3, check=_says("directory"))
def out_default_name_is_directory(tmp: Path) -> Result:
    (tmp / "r.prior.json").mkdir()
    return cli("structprior", ["build", _robot(tmp)])


@case(3, check=_says("file"))
def out_under_file(tmp: Path) -> Result:
    _old(tmp, "f.txt")
    return cli("structprior", ["build", _robot(tmp), "--out", "f.txt/p.json"])


@case(3, check=_both(_says("file"), _nothing_written("p.json")))
def rerun_under_file(tmp: Path) -> Result:
    _old(tmp, "f.txt")
    return cli("structprior", ["build", _robot(tmp), "--out", "p.json", "--rerun", "f.txt/p.rrd"])


@case(3)
def out_unwritable_folder(tmp: Path) -> Result:
    """/proc refuses new files even to root (chmod would not bite when tests run as root)."""
    return cli("structprior", ["build", _robot(tmp), "--out", "/proc/structprior-test.json"])


@case(3, check=_nothing_written("p.json"))
def rerun_unwritable_folder(tmp: Path) -> Result:
    return cli("structprior", ["build", _robot(tmp), "--out", "p.json", "--rerun", "/proc/structprior-test.rrd"])


def _disk_full(limit: int) -> None:
    """Simulate a full disk: writes past ``limit`` bytes fail with EFBIG (isolated processes only)."""
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))


@case(3, check=_unchanged("p.json", OLD), isolate=True, limit_s=60)
def out_disk_full(tmp: Path) -> Result:
    urdf = _robot(tmp)
    _old(tmp, "p.json")
    _disk_full(len(OLD) + 10)  # the old file fits, the new prior (~1 KB) does not
    return cli("structprior", ["build", urdf, "--out", "p.json"])


def _nearly_full_disk() -> None:
    """Simulate a disk with 1 MiB free (isolated processes only): what statvfs reports."""
    real = os.statvfs

    class Full:
        def __init__(self, st):
            self.f_frsize, self.f_bavail = st.f_frsize, 2**20 // st.f_frsize

    os.statvfs = lambda path: Full(real(path))


@case(3, check=_both(_unchanged("p.rrd", OLD), _says("free")), isolate=True, limit_s=60)
def rerun_disk_full(tmp: Path) -> Result:
    """A full disk is refused before Rerun's file sink starts: a write failing inside it can hang the process."""
    urdf = _robot(tmp)
    _old(tmp, "p.rrd")
    _nearly_full_disk()
    return cli("structprior", ["build", urdf, "--out", "p.json", "--rerun", "p.rrd"])


@case(3, check=_says("directory"))
def inspect_out_directory(tmp: Path) -> Result:
    (tmp / "d.rrd").mkdir()
    return cli("structprior", ["inspect", "dls", "--out", "d.rrd"])


@case(3, check=_says("file"))
def inspect_out_under_file(tmp: Path) -> Result:
    _old(tmp, "f.txt")
    return cli("structprior", ["inspect", "dls", "--out", "f.txt/i.rrd"])


@case(3, check=_both(_unchanged("run/checkpoint.pt", OLD), _says("input")))
def inspect_out_is_checkpoint_in_run(tmp: Path) -> Result:
    """`inspect RUN --out RUN/checkpoint.pt` would overwrite the policy it reads."""
    (tmp / "run").mkdir()
    _old(tmp, "run/checkpoint.pt")
    return cli("structprior", ["inspect", "run", "--out", "run/checkpoint.pt"])


@case(3, check=_says("pipe"), isolate=True, limit_s=60)
def inspect_out_fifo(tmp: Path) -> Result:
    os.mkfifo(tmp / "pipe.rrd")
    return cli("structprior", ["inspect", "dls", "--out", "pipe.rrd"])


# --- class 6: priors that cannot be used -------------------------------------------------------
def _limits(lower: str, upper: str, jtype: str = "revolute") -> str:
    text = urdf_text(ARM).replace('<limit lower="-1" upper="1"', f'<limit lower="{lower}" upper="{upper}"', 1)
    return text.replace('type="revolute"', f'type="{jtype}"', 1)


_NO_PRIOR = _nothing_written("p.json")


@case(6, check=_both(_NO_PRIOR, _says("j1", "limits")))
def prior_limits_huge(tmp: Path) -> Result:
    return _build(_robot(tmp, _limits("-1e308", "1e308")))


@case(6, check=_both(_NO_PRIOR, _says("j1", "limits")))
def prior_limits_overflow_square(tmp: Path) -> Result:
    return _build(_robot(tmp, _limits("-1e200", "1e200")))


@case(6, check=_both(_NO_PRIOR, _says("j1", "move")))
def prior_equal_limits(tmp: Path) -> Result:
    text = _limits("0.5", "0.5").replace('<limit lower="-1" upper="1"', '<limit lower="0.5" upper="0.5"')
    return _build(_robot(tmp, text))


@case(6, check=_both(_NO_PRIOR, _says("j1", "move")))
def prior_zero_stroke_prismatic(tmp: Path) -> Result:
    return _build(_robot(tmp, _limits("0", "0", "prismatic")))


@case(6, check=_both(_NO_PRIOR, _says("j2", "axis")))
def prior_zero_axis(tmp: Path) -> Result:
    text = urdf_text(ARM)
    i = text.index('<axis xyz="0 0 1"/>', text.index('name="j2"'))
    return _build(_robot(tmp, text[:i] + '<axis xyz="0 0 0"/>' + text[i + 19 :]))


@case(6, check=_both(_NO_PRIOR, _says("j1", "axis")))
def prior_nan_axis(tmp: Path) -> Result:
    return _build(_robot(tmp, urdf_text(ARM).replace('<axis xyz="0 0 1"/>', '<axis xyz="nan 0 1"/>', 1)))


@case(6, check=_both(_NO_PRIOR, _says("j1", "twice")))
def prior_duplicate_joint_names(tmp: Path) -> Result:
    joints = [*ARM, ("j1", "revolute", "l2", "l3", "0 0 0.2")]
    return _build(_robot(tmp, urdf_text(joints)))


@case(6, check=_both(_NO_PRIOR, _says("l1", "twice")))
def prior_duplicate_link_names(tmp: Path) -> Result:
    return _build(_robot(tmp, urdf_text(ARM, links=["base", "l1", "l1", "l2"])))


def _prior_file(tmp: Path, **change) -> Path:
    """A valid prior file (built by the CLI), then ``change`` applied to its JSON."""
    cli("structprior", ["build", _robot(tmp), "--out", "good.json"])
    d = json.loads((tmp / "good.json").read_text())
    d.update(change)
    p = tmp / "bad.json"
    p.write_text(json.dumps(d))
    return p


def _show(p: Path) -> Result:
    return cli("structprior", ["show", p])


@case(6, check=_says("digits"))
def show_huge_integer(tmp: Path) -> Result:
    p = _prior_file(tmp)
    p.write_text(p.read_text().replace('"velocity_bound": 1.5', '"velocity_bound": 1' + "0" * 5000))
    return _show(p)


@case(6, check=_says("nested"))
def show_deep_nesting(tmp: Path) -> Result:
    p = tmp / "deep.json"
    p.write_text("[" * 100_000 + "]" * 100_000)
    return _show(p)


@case(6, check=_says("source"))
def show_source_wrong_type(tmp: Path) -> Result:
    return _show(_prior_file(tmp, source=["not", "a", "dict"]))


@case(6, check=_says("source"))
def show_source_field_wrong_type(tmp: Path) -> Result:
    return _show(_prior_file(tmp, source={"urdf": 5, "base": [], "ee": None}))


@case(6, check=_says("velocity_bound"))
def show_velocity_bound_nan(tmp: Path) -> Result:
    p = _prior_file(tmp)
    p.write_text(p.read_text().replace('"velocity_bound": 1.5', '"velocity_bound": NaN'))
    return _show(p)


@case(6, check=_says("velocity_bound"))
def show_velocity_bound_negative(tmp: Path) -> Result:
    return _show(_prior_file(tmp, velocity_bound=-1))


@case(6, check=_says("workspace_scale"))
def show_workspace_scale_string(tmp: Path) -> Result:
    return _show(_prior_file(tmp, workspace_scale="far"))


@case(6, check=_says("joint_names"))
def show_joint_names_string(tmp: Path) -> Result:
    return _show(_prior_file(tmp, joint_names="ab"))


@case(6, check=_says("j1", "twice"))
def show_duplicate_joint_names(tmp: Path) -> Result:
    return _show(_prior_file(tmp, joint_names=["j1", "j1"]))


@case(6, check=_says("joint_types"))
def show_unknown_joint_type(tmp: Path) -> Result:
    return _show(_prior_file(tmp, joint_types=["revolute", "banana"]))


@case(6, check=_says("lower"))
def show_lower_above_upper(tmp: Path) -> Result:
    return _show(_prior_file(tmp, lower=[1.0, -1.0], upper=[-1.0, 1.0]))


@case(6, check=_says("'P'"))
def show_matrix_nan(tmp: Path) -> Result:
    p = _prior_file(tmp)
    d = json.loads(p.read_text())
    d["P"][0][1] = float("nan")
    p.write_text(json.dumps(d))
    return _show(p)


@case(6)
def api_from_dict_not_a_dict(tmp: Path) -> Result:
    from structprior import StructuralPrior

    return api(lambda: StructuralPrior.from_dict(["schema", "structprior.prior"]))


# --- class 7: messages that must say what is wrong -----------------------------------------------
@case(7, check=_says("directory"))
def build_directory_as_urdf(tmp: Path) -> Result:
    (tmp / "d.urdf").mkdir()
    return cli("structprior", ["build", tmp / "d.urdf"])


@case(7, check=_says("directory"))
def show_directory(tmp: Path) -> Result:
    (tmp / "d.json").mkdir()
    return _show(tmp / "d.json")


@case(7, check=_says("pipe"), isolate=True, limit_s=30)
def build_fifo_as_urdf(tmp: Path) -> Result:
    os.mkfifo(tmp / "p.urdf")
    return cli("structprior", ["build", tmp / "p.urdf"])


@case(7, check=_says("device"))
def build_device_as_urdf(tmp: Path) -> Result:
    (tmp / "z.urdf").symlink_to("/dev/zero")
    return cli("structprior", ["build", tmp / "z.urdf"])


@case(7, check=_both(_NO_PRIOR, _says("j1", "origin")))
def msg_nan_origin(tmp: Path) -> Result:
    return _build(_robot(tmp, urdf_text(ARM).replace('xyz="0 0 0.3"', 'xyz="nan 0 0.3"')))


@case(7, check=_both(_NO_PRIOR, _says("j1", "rpy")))
def msg_inf_rpy(tmp: Path) -> Result:
    return _build(_robot(tmp, urdf_text(ARM).replace('rpy="0 0 0"', 'rpy="inf 0 0"', 1)))


@case(7, check=_says("ghost", "link"))
def msg_missing_parent_link(tmp: Path) -> Result:
    text = urdf_text([("j1", "revolute", "ghost", "l1", "0 0 0.3"), ("j2", "revolute", "l1", "l2", "0.3 0 0")])
    return _build(_robot(tmp, text.replace('<link name="ghost"/>', "")))


@case(7, check=_says("j1", "parent"))
def msg_joint_without_parent_element(tmp: Path) -> Result:
    return _build(_robot(tmp, urdf_text(ARM).replace('<parent link="base"/>', "")))


@case(7, check=_both(_NO_PRIOR, _says("j2", "revolut", "fixed")))
def msg_unknown_joint_type(tmp: Path) -> Result:
    """A typo would otherwise make the joint silently fixed (one node fewer)."""
    text = urdf_text(ARM)
    i = text.index('type="revolute"', text.index('name="j2"'))
    return _build(_robot(tmp, text[:i] + 'type="revolut"' + text[i + 15 :]))


@case(7, check=_says("j1", "lower", "number"))
def msg_limit_not_a_number(tmp: Path) -> Result:
    return _build(_robot(tmp, urdf_text(ARM).replace('lower="-1"', 'lower="minus one"', 1)))


@case(6, check=_both(_NO_PRIOR, _says("j2m", "multiplier")))
def prior_mimic_nan(tmp: Path) -> Result:
    """A mimic joint on the path with a NaN multiplier would poison every origin after it."""
    joints = [*ARM, ("m", "revolute", "l2", "l3", "0 0 0.2"), ("j3", "revolute", "l3", "l4", "0 0 0.2")]
    text = urdf_text(joints).replace('<child link="l3"/>', '<child link="l3"/><mimic joint="j1" multiplier="nan"/>')
    return _build(_robot(tmp, text.replace('name="m"', 'name="j2m"')))


@case(7, check=_says("one actuated joint", "--ee"))
def msg_single_joint(tmp: Path) -> Result:
    return _build(_robot(tmp, urdf_text([("j1", "revolute", "base", "l1", "0 0 0.3")])))


@case(7, expect="handled")
def msg_entity_in_comment(tmp: Path) -> Result:
    text = urdf_text(ARM).replace("<robot", '<!-- note: <!ENTITY x "y"> and <!DOCTYPE robot> are not used -->\n<robot')
    return _build(_robot(tmp, text))


def _no_secret_out(tmp: Path, r: Result) -> str | None:
    leak = no_secret_under(tmp)
    return f"leak: {leak}" if leak else (f"leak: {SECRET} on stdout/stderr" if SECRET in r.out + r.err else None)


@case(7, check=_both(_no_secret_out, _says("DOCTYPE")))
def keep_refusing_xxe_utf8(tmp: Path) -> Result:
    s = _secret(tmp, "secret.txt")
    text = (
        f'<?xml version="1.0"?><!DOCTYPE robot [<!ENTITY x SYSTEM "file://{s}">]>'
        '<robot name="&x;"><link name="base"/></robot>'
    )
    return _build(_robot(tmp, text))


@case(7, check=_both(_no_secret_out, _says("DOCTYPE")))
def keep_refusing_xxe_utf16(tmp: Path) -> Result:
    s = _secret(tmp, "secret.txt")
    text = (
        f'<?xml version="1.0" encoding="UTF-16"?><!DOCTYPE robot [<!ENTITY x SYSTEM "file://{s}">]><robot name="&x;"/>'
    )
    urdf = _robot(tmp)
    urdf.write_bytes(text.encode("utf-16"))
    return _build(urdf)


@case(7, check=_both(_no_secret_out, _says("DOCTYPE")))
def keep_refusing_external_dtd(tmp: Path) -> Result:
    s = _secret(tmp, "secret.dtd")
    text = f'<?xml version="1.0"?><!DOCTYPE robot SYSTEM "file://{s}"><robot name="t"><link name="base"/></robot>'
    return _build(_robot(tmp, text))


@case(7, check=_both(_no_secret_out, _says("DOCTYPE")))
def keep_refusing_parameter_entity(tmp: Path) -> Result:
    s = _secret(tmp, "secret.dtd")
    text = f'<?xml version="1.0"?><!DOCTYPE robot [<!ENTITY % p SYSTEM "file://{s}"> %p;]><robot name="t"/>'
    return _build(_robot(tmp, text))


@case(7, check=_says("DOCTYPE"), limit_mb=1024)
def keep_refusing_billion_laughs_attribute(tmp: Path) -> Result:
    ents = '<!ENTITY a "aaaaaaaaaa">' + "".join(
        f'<!ENTITY {chr(98 + i)} "{("&" + chr(97 + i) + ";") * 10}">' for i in range(9)
    )
    text = f'<?xml version="1.0"?><!DOCTYPE robot [{ents}]><robot name="&j;"><link name="&j;"/></robot>'
    return _build(_robot(tmp, text))


@case(7, check=_both(_no_secret_out, _says("XInclude")))
def keep_refusing_xinclude(tmp: Path) -> Result:
    s = _secret(tmp, "secret.txt")
    inc = f'<xi:include xmlns:xi="http://www.w3.org/2001/XInclude" href="{s}" parse="text"/>'
    return _build(_robot(tmp, urdf_text(ARM).replace('<link name="base"/>', f'<link name="base">{inc}</link>')))


@case(7, check=_says("l2", "parent", "j2", "j3"))
def msg_link_with_two_parents(tmp: Path) -> Result:
    return _build(_robot(tmp, urdf_text([*ARM, ("j3", "revolute", "base", "l2", "0 0 0.1")])))


@case(7, check=_says("namespace"))
def msg_namespaced_robot(tmp: Path) -> Result:
    return _build(
        _robot(tmp, urdf_text(ARM).replace('<robot name="t">', '<robot xmlns="http://example.org/urdf" name="t">'))
    )


_RAW = ("\n\u009b", "\u009b", "\u202e", "\r")


def _escaped_names(tmp: Path, r: Result) -> str | None:
    bad = [c for c in _RAW if c in r.out or c in r.err]
    return f"message: raw control characters {bad!r} reached the terminal" if bad else None


@case(7, expect="handled", check=_escaped_names)
def msg_control_chars_in_names(tmp: Path) -> Result:
    text = urdf_text(ARM).replace('name="j1"', 'name="j1&#10;fake: line&#13;\u009b31m\u202eevil"')
    text = text.replace('"base"', '"ba&#10;se"')
    return _build(_robot(tmp, text))


@case(7, check=_escaped_names)
def msg_control_chars_in_error(tmp: Path) -> Result:
    return _build(_robot(tmp), "--ee", "x\n\u009b2J\u202e")


@case(7, check=_says("j9", "parent and child"))
def joint_whose_parent_is_its_child(tmp: Path) -> Result:
    """Off the chain, a joint from a link to itself: not a tree (issue 30), refused like two parents."""
    return _build(_robot(tmp, urdf_text([*ARM, ("j9", "revolute", "l1", "l1", "0 0 0.1")])))


@case(7, check=_says("cycle"))
def joints_forming_a_cycle(tmp: Path) -> Result:
    """Two links each the other's parent, apart from the chain: each has one parent, yet no root."""
    extra = [("ja", "revolute", "xa", "xb", "0 0 0.1"), ("jb", "revolute", "xb", "xa", "0 0 0.1")]
    return _build(_robot(tmp, urdf_text([*ARM, *extra])))
