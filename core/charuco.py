"""A ChArUco calibration board: its definition, its printable image and its detection in a frame
(OpenCV's aruco module). Board frame as OpenCV's: origin at the board's top-left corner, x along
the squares' columns, y along their rows, z into the board (the printed face looks towards -z)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_validator

from core.config_loading import StrictModel
from core.geometry import MM

Dictionary = Literal["DICT_4X4_50", "DICT_4X4_100", "DICT_5X5_50", "DICT_5X5_100", "DICT_6X6_50", "DICT_6X6_250"]


class CharucoBoardSpec(StrictModel):
    """As printed: `squares` (columns, rows), the square and marker sides in mm, the marker dictionary."""

    squares: tuple[Annotated[int, Field(ge=3, le=30)], Annotated[int, Field(ge=3, le=30)]] = (7, 5)
    square_mm: Annotated[float, Field(gt=0)] = 5.0
    marker_mm: Annotated[float, Field(gt=0)] = 3.75
    dictionary: Dictionary = "DICT_5X5_100"

    @model_validator(mode="after")
    def _marker_fits(self) -> CharucoBoardSpec:
        if self.marker_mm >= self.square_mm:
            raise ValueError(f"marker_mm ({self.marker_mm}) must be smaller than square_mm ({self.square_mm})")
        return self

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares[0] * self.square_mm * MM, self.squares[1] * self.square_mm * MM

    @property
    def corner_count(self) -> int:
        return (self.squares[0] - 1) * (self.squares[1] - 1)

    def opencv_board(self) -> cv2.aruco.CharucoBoard:
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(self.squares, self.square_mm * MM, self.marker_mm * MM, dictionary)

    def image(self, px_per_mm: float) -> NDArray[np.uint8]:
        """The board as printed, edge to edge (grey levels)."""
        width, height = (round(v / MM * px_per_mm) for v in self.size_m)
        return np.asarray(self.opencv_board().generateImage((width, height), marginSize=0, borderBits=1), dtype=np.uint8)


@dataclass(frozen=True)
class BoardDetection:
    """The ChArUco corners found in one image: ids, board-frame points (m), image points (px)."""

    ids: NDArray[np.int32]
    object_points: NDArray[np.float64]  # (n, 3)
    image_points: NDArray[np.float64]  # (n, 2), in the coordinates of the image given (add a window's origin)

    def __len__(self) -> int:
        return len(self.ids)


def detect_board(spec: CharucoBoardSpec, image: NDArray[np.uint8], min_corners: int = 6) -> BoardDetection | None:
    """The board's corners in an RGB or grey image; None when fewer than `min_corners` are found."""
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    board = spec.opencv_board()
    detector = cv2.aruco.CharucoDetector(board)
    corners, ids, _, _ = detector.detectBoard(gray)
    if corners is None or ids is None or len(ids) < min_corners:
        return None
    object_points, image_points = board.matchImagePoints(corners, ids)  # type: ignore[call-overload]  # the stubs want a list; ChArUco corners come as one array
    planar = np.asarray(object_points, dtype=np.float64).reshape(-1, 3)[:, :2]
    if np.linalg.matrix_rank(planar - planar.mean(axis=0), tol=0.5 * spec.square_mm * MM) < 2:
        return None  # all in one row or column: no pose from them
    return BoardDetection(
        ids=np.asarray(ids, dtype=np.int32).reshape(-1),
        object_points=np.asarray(object_points, dtype=np.float64).reshape(-1, 3),
        image_points=np.asarray(image_points, dtype=np.float64).reshape(-1, 2),
    )
