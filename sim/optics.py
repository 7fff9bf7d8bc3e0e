"""The cameras' lenses as built: distortion, depth of field and diffraction on top of the scene's
pinhole renders, and what the lamp and the board's print add to the picture (shadows, solder mask,
silkscreen). The controller never sees these settings: its calibration says what it believes."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from core.backend import PixelWindow
from core.cell_config import Intrinsics
from core.config_loading import StrictModel

NonNegative = Annotated[float, Field(ge=0)]
Positive = Annotated[float, Field(gt=0)]
BLUR_LEVELS_PX = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0)  # interpolated between, capped at the last


class Optics(StrictModel):
    """Defaults: a pinhole camera (no distortion, everything sharp), no shadows, a plain board."""

    distortion: tuple[float, float, float, float, float] = Field(
        default=(0.0, 0.0, 0.0, 0.0, 0.0), description="the lenses' true distortion (OpenCV k1 k2 p1 p2 k3), both cameras"
    )
    f_number: Positive | None = Field(default=None, description="the lenses' aperture; unset: a pinhole (no defocus, no diffraction)")
    pixel_pitch_um: Positive = 3.45  # Sony IMX264
    wavelength_um: Positive = 0.55  # white LED light, weighted to the sensor's green
    shadows: bool = False  # the key lamp casts shadows (parts, leads and gripper on the board)
    board_print: bool = False  # a mottled solder mask and a silkscreen outline of every footprint
    silkscreen_registration_std_mm: NonNegative = 0.0  # the silkscreen layer against the copper, per board and axis
    silkscreen_line_mm: Positive = 0.15

    @property
    def distorts(self) -> bool:
        return any(value != 0.0 for value in self.distortion)

    def focal_length_m(self, intrinsics: Intrinsics) -> float:
        return 0.5 * (intrinsics.fx + intrinsics.fy) * self.pixel_pitch_um * 1e-6

    def blur_sigma_px(self, depth_m: NDArray[np.float64], focus_m: float, intrinsics: Intrinsics) -> NDArray[np.float64]:
        """The lens's blur at each pixel, as the standard deviation of a Gaussian in pixels: the circle of
        confusion of a thin lens focused at `focus_m` (a disc of diameter c has a standard deviation of
        c/4 per axis) and the Airy core (0.42 wavelength x f-number), added in quadrature."""
        if self.f_number is None:
            return np.zeros_like(depth_m)
        focal = self.focal_length_m(intrinsics)
        aperture = focal / self.f_number
        pitch = self.pixel_pitch_um * 1e-6
        depth = np.where(depth_m > focal, depth_m, focus_m)  # nothing rendered there: as if in focus
        coc = aperture * focal * np.abs(depth - focus_m) / (depth * max(focus_m - focal, 1e-9))
        diffraction = 0.42 * self.wavelength_um * 1e-6 * self.f_number / pitch
        return np.sqrt((coc / 4.0 / pitch) ** 2 + diffraction**2)

    def scaled(self, factor: float) -> Optics:
        """This lens at `factor` times its figures: the distortion and the aperture's diameter (so the
        blur of defocus) scaled, the silkscreen's registration too; 0 is the pinhole and the plain board."""
        if factor == 0:
            return Optics(pixel_pitch_um=self.pixel_pitch_um, wavelength_um=self.wavelength_um)
        f_number = None if self.f_number is None else self.f_number / factor
        distortion = tuple(value * factor for value in self.distortion)
        return self.model_copy(update={"distortion": distortion, "f_number": f_number,
                                       "silkscreen_registration_std_mm": self.silkscreen_registration_std_mm * factor})


@dataclass(frozen=True)
class LensMap:
    """Where each pixel of a window of the real (distorted) image comes from in a pinhole render of
    the window `source` (pixel coordinates relative to it)."""

    source: PixelWindow
    map_x: NDArray[np.float32]
    map_y: NDArray[np.float32]


def lens_map(intrinsics: Intrinsics, window: PixelWindow, distortion: tuple[float, ...]) -> LensMap:
    columns, rows = np.meshgrid(np.arange(window.width) + window.x0, np.arange(window.height) + window.y0)
    distorted = np.stack([columns.ravel(), rows.ravel()], axis=1).astype(np.float64).reshape(-1, 1, 2)
    matrix = intrinsics.matrix()
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-9)
    pinhole = cv2.undistortPoints(distorted, matrix, np.asarray(distortion, dtype=float), None, matrix, criteria=criteria).reshape(-1, 2)
    x0, y0 = math.floor(float(pinhole[:, 0].min())) - 2, math.floor(float(pinhole[:, 1].min())) - 2
    width = math.ceil(float(pinhole[:, 0].max())) - x0 + 3
    height = math.ceil(float(pinhole[:, 1].max())) - y0 + 3
    shape = (window.height, window.width)
    return LensMap(PixelWindow(x0, y0, width, height), (pinhole[:, 0] - x0).reshape(shape).astype(np.float32),
                   (pinhole[:, 1] - y0).reshape(shape).astype(np.float32))


def blur_by_depth(image: NDArray[np.float32], sigma_px: NDArray[np.float64]) -> NDArray[np.float32]:
    """Each pixel blurred by its own Gaussian: the blurred copies at the two levels around its sigma,
    weighted linearly. Each level is blurred only over the box of the pixels that use it (with the
    kernel's reach around it), which gives the same pixels as blurring the whole image."""
    levels = np.asarray(BLUR_LEVELS_PX, dtype=np.float32)
    sigma = np.clip(sigma_px, 0.0, levels[-1]).astype(np.float32)
    if float(sigma.max()) == 0.0:
        return image
    upper = np.clip(np.searchsorted(levels, sigma, side="left"), 1, len(levels) - 1)
    lower = upper - 1
    upper_weight = (sigma - levels[lower]) / (levels[upper] - levels[lower])
    height, width = sigma.shape
    out = np.zeros_like(image, dtype=np.float32)
    for k in range(int(lower.min()), int(upper.max()) + 1):
        weight = np.where(upper == k, upper_weight, 0.0) + np.where(lower == k, 1.0 - upper_weight, 0.0)
        rows, columns = np.flatnonzero(weight.any(axis=1)), np.flatnonzero(weight.any(axis=0))
        if rows.size == 0:
            continue
        r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(columns[0]), int(columns[-1]) + 1
        level = float(levels[k])
        if level == 0.0:
            blurred = image[r0:r1, c0:c1]
        else:
            reach = math.ceil(4.0 * level) + 2  # OpenCV's float kernel spans 4 sigma each side
            pr0, pr1, pc0, pc1 = max(r0 - reach, 0), min(r1 + reach, height), max(c0 - reach, 0), min(c1 + reach, width)
            patch = np.asarray(cv2.GaussianBlur(image[pr0:pr1, pc0:pc1], (0, 0), level, borderType=cv2.BORDER_REFLECT), dtype=np.float32)
            blurred = patch[r0 - pr0 : r1 - pr0, c0 - pc0 : c1 - pc0]
        out[r0:r1, c0:c1] += blurred * weight[r0:r1, c0:c1, None].astype(np.float32)
    return out


def through_lens(image: NDArray[np.float32], depth_m: NDArray[np.float64] | None, optics: Optics, intrinsics: Intrinsics,
                 focus_m: float, lens: LensMap | None) -> NDArray[np.float32]:
    """A pinhole render (of `lens.source` where the lens distorts) as the sensor receives it."""
    if optics.f_number is not None and depth_m is not None:
        image = blur_by_depth(image, optics.blur_sigma_px(depth_m, focus_m, intrinsics))
    if lens is not None:
        image = np.asarray(cv2.remap(image, lens.map_x, lens.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE), dtype=np.float32)
    return image
