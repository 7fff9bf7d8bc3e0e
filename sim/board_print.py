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
MOTTLE_PX_PER_MM = 2.0
SILKSCREEN = (0.92, 0.92, 0.88)


def board_print(recipes: Sequence[Recipe], size_mm: tuple[float, float], mask_rgb: Sequence[float], registration_mm: NDArray[np.float64],
                line_mm: float, rng: np.random.Generator) -> NDArray[np.uint8]:
    """The board's top face as an RGBA texture, edge to edge, row 0 at the board's -y edge and column 0 at
    its -x edge: the mask's colour mottled (a coat of uneven thickness, some 4 % in brightness over
    millimetres) and grained, each footprint's body outline in silkscreen shifted by `registration_mm`."""
    width, height = (max(2, round(v * PRINT_PX_PER_MM)) for v in size_mm)
    # the mottling varies over millimetres: drawn at MOTTLE_PX_PER_MM and scaled up, which looks the same and
    # costs a hundredth of blurring the whole texture by 2 mm
    coarse_size = (max(2, round(size_mm[0] * MOTTLE_PX_PER_MM)), max(2, round(size_mm[1] * MOTTLE_PX_PER_MM)))
    field = cv2.GaussianBlur(rng.standard_normal((coarse_size[1], coarse_size[0]), dtype=np.float32), (0, 0), 2.0 * MOTTLE_PX_PER_MM)
    field = cv2.resize(np.asarray(field, dtype=np.float32), (width, height), interpolation=cv2.INTER_LINEAR)
    coarse = field / max(float(np.std(field)), 1e-9)
    grain = rng.standard_normal((height, width), dtype=np.float32)
    brightness = np.asarray(1.0 + 0.04 * coarse + 0.015 * grain, dtype=np.float32)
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
    mask = np.asarray(mask_rgb, dtype=np.float32)
    out = np.empty((height, width, 4), dtype=np.uint8)
    for channel in range(3):  # the mask's colour, rounded to 8 bits (the brightness is positive)
        out[..., channel] = cv2.convertScaleAbs(brightness, alpha=255.0 * float(mask[channel]))
    out[..., 3] = 255
    rows, columns = np.nonzero(ink)  # the silkscreen over it, blended where its lines' antialiased edges are
    alpha = (ink[rows, columns].astype(np.float32) / 255.0)[:, None]
    under = np.clip(mask[None, :] * brightness[rows, columns][:, None], 0.0, 1.0)
    blended = under * (1.0 - alpha) + np.asarray(SILKSCREEN, dtype=np.float32) * alpha
    out[rows, columns, :3] = np.clip(blended * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return out
