"""The LIBERO-mini arena: a floor, a table, shadow-free lights and the fixed ``front`` camera.

Rendering speed on a software OpenGL stack is dominated by the shadow map (docs/design.md,
section 9), so lights cast no shadows, materials do not reflect and multi-sampling is off, unless
``pretty=True`` (for videos). The table top is at z = 0 in the arena frame.
"""

from __future__ import annotations

from dm_control import composer

TABLE_HALF_SIZE = (0.35, 0.35)
TABLE_THICKNESS = 0.02


class TableArena(composer.Arena):
    """A table with a front camera; ``pretty`` turns shadows, reflections and MSAA back on."""

    def _build(self, name: str = "table_arena", pretty: bool = False) -> None:
        super()._build(name=name)
        model = self.mjcf_model
        model.visual.quality.offsamples = 4 if pretty else 0
        model.visual.quality.shadowsize = 4096 if pretty else 0
        model.visual.headlight.ambient = (0.35, 0.35, 0.35)
        model.visual.headlight.diffuse = (0.5, 0.5, 0.5)
        floor = model.asset.add("material", name="floor", rgba=(0.35, 0.35, 0.38, 1), reflectance=0.1 if pretty else 0)
        wood = model.asset.add("material", name="table", rgba=(0.62, 0.5, 0.38, 1), reflectance=0.0)
        model.worldbody.add("geom", name="floor", type="plane", size=(2, 2, 0.1), pos=(0, 0, -0.75), material=floor)
        model.worldbody.add("geom", name="table", type="box", material=wood,
                            size=(*TABLE_HALF_SIZE, TABLE_THICKNESS / 2), pos=(0, 0, -TABLE_THICKNESS / 2),
                            friction=(1.0, 0.005, 0.0001))
        model.worldbody.add("light", name="key", pos=(0.3, -0.6, 1.2), dir=(-0.2, 0.5, -1), diffuse=(0.6, 0.6, 0.6),
                            castshadow=pretty)
        model.worldbody.add("light", name="fill", pos=(-0.4, 0.3, 1.0), dir=(0.3, -0.2, -1), diffuse=(0.3, 0.3, 0.3),
                            castshadow=False)
        model.worldbody.add("camera", name="front", pos=(0.0, -0.62, 0.48), xyaxes=(1, 0, 0, 0, 0.62, 0.78), fovy=50)
