"""The schema of scene JSON files (``Scene.save`` / ``rlpf-dock scenario show --out``).

:func:`load_scene_file` reads a scene file with a size limit, checks every field (ScenarioError
naming the file, the JSON path of the field, its value and the rule) and builds the
:class:`sim.world.Scene`, loading each pallet's model so that an unknown model fails here, not
in the middle of a simulation.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from models.errors import RlpfDockError, ScenarioError
from models.files import MB, decode_text, read_bounded
from models.schema import Doc, Field

MAX_SCENE_BYTES = 16 * MB
MAX_PALLETS = 100
MAX_OBSTACLES = 10_000
MAX_SOLIDS = 1000
SCENE_KEYS = ("name", "seed", "lighting", "laser_height", "X_WL", "tags", "laser_pitch",
              "laser_roll", "pallets", "obstacles")
_XY = {"ge": -1e4, "le": 1e4, "unit": "m"}


class MalformedSceneError(ScenarioError):
    """A scene file that breaks its schema (names the file, the JSON path, value and rule)."""

    @classmethod
    def at(cls, file, field, value, rule, line=None):
        return super().at(file, field, value, f"{rule} (malformed scene file)", line)


def _pose(f: Field) -> tuple[float, float, float]:
    """[x (m), y (m), yaw (rad)] with |x|, |y| <= 10 km and |yaw| <= 4 pi."""
    x, y, yaw = f.seq(length=3)
    return x.num(**_XY), y.num(**_XY), yaw.num(ge=-4 * math.pi, le=4 * math.pi, unit="rad")


def _solid(f: Field) -> None:
    f.mapping(("shape", "X_WS", "size", "z0", "color_rgb"))
    f["shape"].str(choices=("box", "cylinder"))
    _pose(f["X_WS"])
    f["size"].vec(3, gt=0.0, le=1e3, unit="m")
    f.get("z0", 0.0).num(ge=-1e3, le=1e3, unit="m")
    f.get("color_rgb", [0.5, 0.5, 0.5]).vec(3, ge=0.0, le=1.0)


def validate_scene(d, where: str) -> None:
    """Check the mapping of a scene file against the schema (ScenarioError on the first bad
    field)."""
    from sim.world import LIGHTING, OBSTACLE_KINDS

    f = Doc(where, MalformedSceneError).root(d).mapping(SCENE_KEYS)
    f["name"].str(200)
    f.get("seed", 0).int(ge=0, le=2**63 - 1)
    f.get("lighting", "normal").str(choices=LIGHTING)
    f.get("laser_height", 0.06).num(gt=0.0, le=10.0, unit="m")
    _pose(f.get("X_WL", [0.0, 0.0, 0.0]))
    for k in ("laser_pitch", "laser_roll"):
        f.get(k, 0.0).num(ge=-math.pi / 4, le=math.pi / 4, unit="rad")
    for t in f.get("tags", []).seq(max_len=1000):
        t.str(200)
    for p in f.get("pallets", []).seq(max_len=MAX_PALLETS):
        p.mapping(("model", "X_WP", "built"))
        p["model"].str(200)
        _pose(p["X_WP"])
        if p.has("built"):
            p["built"].mapping().finite_tree()
    for o in f.get("obstacles", []).seq(max_len=MAX_OBSTACLES):
        o.mapping(("kind", "label", "solids"))
        o["kind"].str(choices=OBSTACLE_KINDS)
        o.get("label", "").str(200)
        for s in o["solids"].seq(min_len=1, max_len=MAX_SOLIDS):
            _solid(s)


def load_scene_file(path: str | Path):
    """The :class:`sim.world.Scene` of a scene JSON file, validated."""
    from sim.world import Scene

    where = str(path)
    text = decode_text(read_bounded(path, MAX_SCENE_BYTES, "scene file", ScenarioError),
                       where, "scene file", ScenarioError)
    try:
        d = json.loads(text)  # NaN, Infinity and 1e999 are rejected by the schema
    except json.JSONDecodeError as e:
        raise ScenarioError(f"{where}:{e.lineno}: not valid JSON: {e.msg}") from e
    except (ValueError, RecursionError) as e:  # > 4300-digit integers, deep nesting
        raise ScenarioError(f"{where}: not a valid scene file: {str(e)[:200]}") from e
    validate_scene(d, where)
    scene = Scene.from_dict(d)
    for i, p in enumerate(scene.pallets):
        try:
            p.model  # noqa: B018 - an unknown or malformed pallet model fails here
        except RlpfDockError as e:
            raise ScenarioError(f"{where}: pallets[{i}].model = {p.model_name!r}: {e}") from e
    return scene
