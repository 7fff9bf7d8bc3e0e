"""What a real board's surface shows besides its copper: a solder mask that is not one flat colour,
and a silkscreen outline of every footprint, printed off register from the copper."""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from core.recipe import Recipe

PRINT_PX_PER_MM = 20.0  # finer than the cameras' ~32 px/mm at the board
SILKSCREEN = (0.92, 0.92, 0.88)


def board_print(recipes: Sequence[Recipe], size_mm: tuple[float, float], mask_rgb: Sequence[float], registration_mm: NDArray[np.float64],
                line_mm: float, rng: np.random.Generator) -> NDArray[np.uint8]:
    """The board's top face as an RGBA texture, edge to edge, row 0 at the board's -y edge and column 0 at
    its -x edge: the mask's colour mottled (a coat of uneven thickness, some 4 % in brightness over
    millimetres) and grained, each footprint's body outline in silkscreen shifted by `registration_mm`."""
    width, height = (max(2, round(v * PRINT_PX_PER_MM)) for v in size_mm)
    field = cv2.GaussianBlur(rng.normal(0.0, 1.0, size=(height, width)).astype(np.float32), (0, 0), 2.0 * PRINT_PX_PER_MM)
    coarse = np.asarray(field, dtype=np.float32) / max(float(np.std(field)), 1e-9)
    grain = rng.normal(0.0, 1.0, size=(height, width)).astype(np.float32)
    brightness = 1.0 + 0.04 * coarse + 0.015 * grain
    rgb = np.clip(np.asarray(mask_rgb, dtype=np.float32)[None, None, :] * brightness[..., None], 0.0, 1.0)
    ink = np.zeros((height, width), dtype=np.uint8)
    thickness = max(1, round(line_mm * PRINT_PX_PER_MM))

    def pixel(x_mm: float, y_mm: float) -> tuple[int, int]:
        return (round((x_mm + size_mm[0] / 2 + registration_mm[0]) * PRINT_PX_PER_MM * 16),
                round((y_mm + size_mm[1] / 2 + registration_mm[1]) * PRINT_PX_PER_MM * 16))

    for recipe in recipes:
        bx, by = recipe.target.board_position_mm
        yaw = math.radians(recipe.target.board_rotation_deg)
        body_x, body_y = recipe.body.size_mm[0], recipe.body.size_mm[1]
        if recipe.body.shape == "cylinder":
            centre = pixel(bx, by)
            radius = round(body_x / 2 * PRINT_PX_PER_MM * 16)
            cv2.circle(ink, centre, radius, 255, thickness, cv2.LINE_AA, shift=4)
            continue
        c, s = math.cos(yaw), math.sin(yaw)
        corners = [(bx + c * x - s * y, by + s * x + c * y)
                   for x, y in ((-body_x / 2, -body_y / 2), (body_x / 2, -body_y / 2), (body_x / 2, body_y / 2), (-body_x / 2, body_y / 2))]
        outline = np.array([pixel(x, y) for x, y in corners], dtype=np.int32)
        cv2.polylines(ink, [outline], True, 255, thickness, cv2.LINE_AA, shift=4)
    alpha = (ink.astype(np.float32) / 255.0)[..., None]
    rgb = rgb * (1.0 - alpha) + np.asarray(SILKSCREEN, dtype=np.float32) * alpha
    out = np.empty((height, width, 4), dtype=np.uint8)
    out[..., :3] = np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
    out[..., 3] = 255
    return out
