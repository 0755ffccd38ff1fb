"""Objects on the table: coloured cubes (free to move), a bin and a plate (fixed).

Colours are the course's colour-blind-safe palette; the instructions name them ("red", "green",
"blue", "yellow"), so the names are chosen to match how the colours look.
"""

from __future__ import annotations

from dm_control import composer, mjcf

CUBE_HALF = 0.02
COLOURS = {"red": (0.84, 0.22, 0.12, 1), "green": (0.0, 0.62, 0.45, 1), "blue": (0.0, 0.45, 0.70, 1),
           "yellow": (0.94, 0.89, 0.26, 1)}
BIN_HALF, BIN_WALL, BIN_HEIGHT = 0.06, 0.006, 0.04
PLATE_RADIUS, PLATE_HALF_HEIGHT = 0.055, 0.004


class MJCFEntity(composer.Entity):
    """A composer entity whose ``_build`` sets ``self._mjcf_root``; shared by the props and the robot."""

    @property
    def mjcf_model(self):
        """The entity's MJCF model."""
        return self._mjcf_root


class Cube(MJCFEntity):
    """A 4 cm cube of one colour; add it with ``arena.add_free_entity``."""

    def _build(self, colour: str, name: str | None = None) -> None:
        if colour not in COLOURS:
            raise ValueError(f"unknown colour {colour!r}; expected one of {sorted(COLOURS)}")
        self.colour = colour
        self._mjcf_root = mjcf.RootElement(model=name or f"{colour}_cube")
        self.geom = self._mjcf_root.worldbody.add("geom", name="cube", type="box", size=(CUBE_HALF,) * 3,
                                                  rgba=COLOURS[colour], mass=0.05, friction=(1.0, 0.005, 0.0001))


class Bin(MJCFEntity):
    """An open box: a floor and four walls; a cube is in it when it lies inside the walls."""

    def _build(self, name: str = "bin") -> None:
        self._mjcf_root = mjcf.RootElement(model=name)
        rgba = (0.45, 0.45, 0.5, 1)
        body = self._mjcf_root.worldbody
        body.add("geom", name="floor", type="box", size=(BIN_HALF, BIN_HALF, 0.003), pos=(0, 0, 0.003), rgba=rgba)
        h = BIN_HEIGHT / 2
        for i, (x, y, sx, sy) in enumerate([(BIN_HALF, 0, BIN_WALL, BIN_HALF), (-BIN_HALF, 0, BIN_WALL, BIN_HALF),
                                            (0, BIN_HALF, BIN_HALF, BIN_WALL), (0, -BIN_HALF, BIN_HALF, BIN_WALL)]):
            body.add("geom", name=f"wall{i}", type="box", size=(sx, sy, h), pos=(x, y, h), rgba=rgba)


class Plate(MJCFEntity):
    """A flat white disc; a cube is on it when it rests on its top inside its rim."""

    def _build(self, name: str = "plate") -> None:
        self._mjcf_root = mjcf.RootElement(model=name)
        self._mjcf_root.worldbody.add("geom", name="disc", type="cylinder", size=(PLATE_RADIUS, PLATE_HALF_HEIGHT),
                                      pos=(0, 0, PLATE_HALF_HEIGHT), rgba=(0.93, 0.93, 0.9, 1))
