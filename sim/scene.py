"""The rendered fixture: table, PCB with pads and holes, parts with pins, gripper, cameras."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from core.backend import PixelWindow
from core.cell_config import Intrinsics
from core.errors import BackendError
from core.geometry import MM, Pose, Vector, matrix_to_quaternion_wxyz
from core.recipe import Pin, Recipe
from sim.config import SimBackendConfig

COPPER = (0.80, 0.55, 0.28)
TIN = (0.78, 0.78, 0.74)
HOLE = (0.02, 0.02, 0.02)
GRIPPER = (0.55, 0.57, 0.60)
TABLE = (0.45, 0.45, 0.47)
PAD_THICKNESS = 0.035 * MM
PARKED = Pose(np.array([0.0, 0.0, -5.0]))
SHADERS_DIR = Path(__file__).with_name("shaders")  # SAPIEN's minimal shaders with a 3x3 shadow filter


def _sapien_pose(pose: Pose) -> Any:
    import sapien

    return sapien.Pose(pose.position.tolist(), matrix_to_quaternion_wxyz(pose.rotation).tolist())


# Cylinders in SAPIEN run along their local x axis; this turns them upright.
_UPRIGHT = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


def _x_along(direction: Vector) -> Vector:
    """A rotation taking the local x axis onto `direction` (for a lead that is not straight)."""
    d = np.asarray(direction, dtype=float) / float(np.linalg.norm(direction))
    x = np.array([1.0, 0.0, 0.0])
    axis = np.cross(x, d)
    sin, cos = float(np.linalg.norm(axis)), float(x @ d)
    if sin < 1e-12:
        return np.eye(3) if cos > 0 else np.diag([-1.0, 1.0, -1.0])
    k = axis / sin
    skew = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + sin * skew + (1 - cos) * skew @ skew


class FixtureScene:
    """Owns the SAPIEN scene. Created in the backend's connect(), never at import or init."""

    def __init__(self, settings: SimBackendConfig, recipes: Sequence[Recipe], board_size_mm: Sequence[float],
                 board_centre_m: Vector) -> None:
        try:
            import sapien
        except ImportError as exc:  # pragma: no cover - depends on the installation
            raise BackendError(f"sim backend: SAPIEN is not installed ({exc}); run scripts/install.sh") from None
        self._sapien = sapien
        self._settings = settings
        self._board_size_m = tuple(v * MM for v in board_size_mm)
        try:
            sapien.render.set_camera_shader_dir(str(SHADERS_DIR / "minimal") if settings.shader == "minimal" else settings.shader)
            self.scene = sapien.Scene()
        except RuntimeError as exc:
            raise BackendError(
                f"sim backend: SAPIEN found no Vulkan rendering device ({exc}). Install Mesa's "
                "Vulkan driver >= 24.3 (scripts/install.sh does it; on Debian 12 from bookworm-backports)."
            ) from None
        self._board_centre_m = np.asarray(board_centre_m, dtype=float)
        self._key_direction: tuple[float, ...] = (0.3, 0.5, -1.0)
        self._key_light = self._add_key_light(self._key_direction, [1.0, 1.0, 1.0])
        self._fill_light = self.scene.add_directional_light([-0.6, -0.2, -1.0], [0.4, 0.4, 0.4])
        self.scene.set_ambient_light([0.35, 0.35, 0.35])
        self._recipes = {recipe.name: recipe for recipe in recipes}
        table = self.scene.create_actor_builder()
        table.add_box_visual(
            _sapien_pose(Pose(np.array([0.3, 0.0, -0.01]))),
            half_size=[1.0, 1.0, 0.01],
            material=self._material(TABLE, roughness=0.9),
        )
        table.build_kinematic(name="table")
        self._board: Any = None
        self._board_print: Any = None
        self._appearance = dict(self._recipes)  # what each part looks like now (a supplier may change it)
        self._bent: set[str] = set()
        self._parts = {name: self._build_part(recipe) for name, recipe in self._recipes.items()}
        self._grippers = {name: self._build_gripper(recipe) for name, recipe in self._recipes.items()}
        self._cameras: dict[tuple[str, int, int], Any] = {}
        self._calibration_board: Any = None

    def _add_key_light(self, direction: Sequence[float], rgb: Sequence[float]) -> Any:
        if not self._settings.optics.shadows:
            return self.scene.add_directional_light(list(direction), list(rgb))
        # a shadow map over the board alone, not the 10 m SAPIEN assumes: ~120 um a texel on the default
        # board, filtered over 3 x 3 texels (sim/shaders), a penumbra of ~0.35 mm: a lamp of ~4 degrees
        # seen from a lead's tip 5 mm above the board
        half = 0.6 * math.hypot(self._board_size_m[0], self._board_size_m[1])
        return self.scene.add_directional_light(list(direction), list(rgb), shadow=True, position=self._board_centre_m.tolist(),
                                                shadow_scale=half, shadow_near=-0.3, shadow_far=0.3, shadow_map_size=1024)

    def _textured_quad(self, image: NDArray[np.uint8], corners: NDArray[np.float32], normal: Sequence[float], roughness: float) -> Any:
        """An entity showing `image` (RGBA, row 0 at the first corner's edge) on the quad `corners`
        (4 x 3), its face towards `normal`, seen from both sides."""
        sapien = self._sapien
        texture = sapien.render.RenderTexture2D(image, "R8G8B8A8Unorm", mipmap_levels=6, filter_mode="linear",
                                                address_mode="edge", srgb=False)
        material = sapien.render.RenderMaterial(base_color=[1.0, 1.0, 1.0, 1.0], roughness=roughness)
        material.base_color_texture = texture
        uvs = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float32)
        normals = np.tile(np.asarray(normal, dtype=np.float32), (4, 1))
        triangles = np.array([[0, 2, 1], [0, 3, 2], [0, 1, 2], [0, 2, 3]], dtype=np.uint32)
        body = sapien.render.RenderBodyComponent()
        body.attach(sapien.render.RenderShapeTriangleMesh(corners.astype(np.float32), triangles, normals, uvs, material))
        entity = sapien.Entity()
        entity.add_component(body)
        self.scene.add_entity(entity)
        return entity

    def show_calibration_board(self, image: NDArray[np.uint8] | None, size_m: tuple[float, float] = (0.0, 0.0)) -> None:
        """A printed board (`image`, grey levels, edge to edge) of `size_m` in OpenCV's board frame,
        its face towards -z; None removes it. Placed with `place(..., calibration_board=...)`."""
        if self._calibration_board is not None:
            self.scene.remove_entity(self._calibration_board)
            self._calibration_board = None
        if image is None:
            return
        rgba = np.dstack([image, image, image, np.full_like(image, 255)])
        width, height = size_m
        vertices = np.array([[0, 0, 0], [width, 0, 0], [width, height, 0], [0, height, 0]], dtype=np.float32)
        entity = self._textured_quad(rgba, vertices, (0.0, 0.0, -1.0), roughness=0.9)
        entity.set_pose(_sapien_pose(PARKED))
        self._calibration_board = entity

    def _material(self, rgb: Sequence[float], roughness: float = 0.6, metallic: float = 0.0) -> Any:
        return self._sapien.render.RenderMaterial(
            base_color=[*rgb, 1.0], roughness=roughness, metallic=metallic
        )

    def _add_cylinder(self, builder: Any, centre: Vector, radius: float, height: float, rgb: Sequence[float], **kw: float) -> None:
        builder.add_cylinder_visual(
            _sapien_pose(Pose(centre, _UPRIGHT)), radius=radius, half_length=height / 2, material=self._material(rgb, **kw)
        )

    def _add_box(self, builder: Any, centre: Vector, size: Sequence[float], rgb: Sequence[float], **kw: float) -> None:
        builder.add_box_visual(
            _sapien_pose(Pose(centre)), half_size=[s / 2 for s in size], material=self._material(rgb, **kw)
        )

    def rebuild_board(self, cell_from_board: Pose, hole_errors: dict[str, NDArray[np.float64]],
                      printed: NDArray[np.uint8] | None = None) -> None:
        """A new PCB in the fixture: pads and holes drawn where they truly are, on its print (an RGBA
        texture of the top face, `sim.board_print`) where given."""
        if self._board is not None:
            self.scene.remove_actor(self._board)
        if self._board_print is not None:
            self.scene.remove_entity(self._board_print)
            self._board_print = None
        board = self._settings.board
        builder = self.scene.create_actor_builder()
        sx, sy, thickness = self._board_size_m
        self._add_box(builder, np.array([0.0, 0.0, -thickness / 2]), (sx, sy, thickness), board.color, roughness=0.5)
        for name, recipe in self._recipes.items():
            target = recipe.target
            yaw = math.radians(target.board_rotation_deg)
            origin = np.array([target.board_position_mm[0] * MM, target.board_position_mm[1] * MM, 0.0])
            for pin, error in zip(recipe.pins, hole_errors[name], strict=True):
                local = np.array([pin.position_mm[0] * MM, pin.position_mm[1] * MM, 0.0])
                centre = origin + Pose.from_xyz_yaw((0.0, 0.0, 0.0), yaw).apply(local)
                centre[:2] += error
                self._add_cylinder(builder, centre + [0, 0, PAD_THICKNESS / 2], pin.pad_diameter_mm * MM / 2,
                                   PAD_THICKNESS, COPPER, roughness=0.35, metallic=0.8)
                self._add_cylinder(builder, centre + [0, 0, PAD_THICKNESS / 2], pin.hole_diameter_mm * MM / 2,
                                   PAD_THICKNESS * 1.3, HOLE, roughness=1.0)
        self._board = builder.build_kinematic(name="pcb")
        self._board.set_pose(_sapien_pose(cell_from_board))
        if printed is not None:
            lift = 0.002 * MM  # on the mask, under the pads' copper
            corners = np.array([[-sx / 2, -sy / 2, lift], [sx / 2, -sy / 2, lift], [sx / 2, sy / 2, lift], [-sx / 2, sy / 2, lift]])
            self._board_print = self._textured_quad(printed, corners.astype(np.float32), (0.0, 0.0, 1.0), roughness=0.35)
            self._board_print.set_pose(_sapien_pose(cell_from_board))

    def replace_part_appearance(self, recipe: Recipe, color: Sequence[float] | None, scale: float) -> None:
        """Another supplier's part: same pins, another body colour or size."""
        size = tuple(v * scale for v in recipe.body.size_mm)
        body = recipe.body.model_copy(update={"color": tuple(color) if color is not None else recipe.body.color, "size_mm": size})
        self._appearance[recipe.name] = recipe.model_copy(update={"body": body})
        self.scene.remove_actor(self._parts[recipe.name])
        self._parts[recipe.name] = self._build_part(self._appearance[recipe.name])
        self._bent.discard(recipe.name)

    def shape_leads(self, recipe: Recipe, tip_offsets: NDArray[np.float64] | None,
                    length_deltas: NDArray[np.float64] | None = None) -> None:
        """The part in hand with its leads as they really are (each tip offset in-plane and each lead's
        length error; None: as drawn)."""
        if tip_offsets is None and length_deltas is None and recipe.name not in self._bent:
            return
        self.scene.remove_actor(self._parts[recipe.name])
        self._parts[recipe.name] = self._build_part(self._appearance[recipe.name], tip_offsets, length_deltas)
        if tip_offsets is None and length_deltas is None:
            self._bent.discard(recipe.name)
        else:
            self._bent.add(recipe.name)

    def _build_part(self, recipe: Recipe, tip_offsets: NDArray[np.float64] | None = None,
                    length_deltas: NDArray[np.float64] | None = None) -> Any:
        builder = self.scene.create_actor_builder()
        body = recipe.body
        width, depth, height = (v * MM for v in body.size_mm)
        centre = np.array([0.0, 0.0, height / 2])
        if body.shape == "cylinder":
            self._add_cylinder(builder, centre, width / 2, height, body.color, roughness=0.4)
        else:
            self._add_box(builder, centre, (width, depth, height), body.color, roughness=0.5)
        for index, pin in enumerate(recipe.pins):
            root = np.array([pin.position_mm[0] * MM, pin.position_mm[1] * MM, 0.0])
            if pin.exit_height_mm is not None:  # out of the body's side, along to its shoulder, down to the bottom's plane
                shoulder = root + np.array([0.0, 0.0, pin.exit_height_mm * MM])
                face = body.exit_face(pin.position_mm)
                if face is not None:
                    axis = 0 if face[0] == "x" else 1
                    leaves = shoulder.copy()
                    leaves[axis] = face[1] * body.size_mm[axis] * MM / 2
                    self._add_lead(builder, pin, leaves, shoulder)
                self._add_lead(builder, pin, shoulder, root)
            tip = root + np.array([0.0, 0.0, -pin.length_mm * MM - (0.0 if length_deltas is None else float(length_deltas[index]))])
            if tip_offsets is not None:
                tip[:2] += tip_offsets[index]
            self._add_lead(builder, pin, root, tip)
        actor = builder.build_kinematic(name=f"part-{recipe.name}")
        actor.set_pose(_sapien_pose(PARKED))
        return actor

    def _add_lead(self, builder: Any, pin: Pin, start: Vector, end: Vector) -> None:
        """A straight stretch of a lead, its cross-section the pin's."""
        run = end - start
        length = float(np.linalg.norm(run))
        if length <= 0:
            return
        if np.allclose(run[:2], 0.0):  # upright, as every lead that is not bent
            centre = (start + end) / 2
            if pin.shape == "round":
                self._add_cylinder(builder, centre, pin.size_mm * MM / 2, length, TIN, roughness=0.3, metallic=0.9)
            else:
                self._add_box(builder, centre, (pin.size_mm * MM, pin.size_mm * MM, length), TIN, roughness=0.3, metallic=0.9)
            return
        pose = _sapien_pose(Pose((start + end) / 2, _x_along(run)))
        material = self._material(TIN, roughness=0.3, metallic=0.9)
        if pin.shape == "round":
            builder.add_cylinder_visual(pose, radius=pin.size_mm * MM / 2, half_length=length / 2, material=material)
        else:
            side = pin.size_mm * MM
            builder.add_box_visual(pose, half_size=[length / 2, side / 2, side / 2], material=material)

    def _build_gripper(self, recipe: Recipe) -> Any:
        """Parallel fingers fitted to this component's body (component-specific fingers), closing along
        the axis the recipe grips it by."""
        builder = self.scene.create_actor_builder()
        width, depth, height = (v * MM for v in recipe.body.size_mm)
        across_x = recipe.body.gripped_axis == "x"
        gripped, along = (width, depth) if across_x else (depth, width)
        finger = 3.0 * MM
        grip_low = height * 0.45
        finger_height = height - grip_low + 12 * MM
        for side in (-1.0, 1.0):
            offset = side * (gripped / 2 + finger / 2)
            centre = np.array([offset, 0.0, grip_low + finger_height / 2]) if across_x else np.array([0.0, offset, grip_low + finger_height / 2])
            size = (finger, min(along, 12 * MM), finger_height) if across_x else (min(along, 12 * MM), finger, finger_height)
            self._add_box(builder, centre, size, GRIPPER, metallic=0.6)
        palm_z = grip_low + finger_height + 4 * MM
        palm = (gripped + 2 * finger + 6 * MM, 20 * MM, 8 * MM) if across_x else (20 * MM, gripped + 2 * finger + 6 * MM, 8 * MM)
        self._add_box(builder, np.array([0.0, 0.0, palm_z]), palm, GRIPPER, metallic=0.6)
        actor = builder.build_kinematic(name=f"gripper-{recipe.name}")
        actor.set_pose(_sapien_pose(PARKED))
        return actor

    def place(self, tool: str | None, cell_from_tcp: Pose, parts: dict[str, Pose], calibration_board: Pose | None = None) -> None:
        """Show the gripper `tool` at the TCP, each listed part at its pose and the calibration
        board, if shown, at its pose; park the rest, out of the renderer's passes."""
        for name, actor in self._grippers.items():
            self._show(actor, cell_from_tcp if name == tool else None)
        for name, actor in self._parts.items():
            self._show(actor, parts.get(name))
        if self._calibration_board is not None:
            self._show(self._calibration_board, calibration_board)

    def _show(self, actor: Any, pose: Pose | None) -> None:
        actor.set_pose(_sapien_pose(PARKED if pose is None else pose))
        body = actor.find_component_by_type(self._sapien.render.RenderBodyComponent)
        if body is None or body.is_enabled == (pose is not None):
            return
        if pose is None:
            body.disable()
        else:
            body.enable()

    def add_lamp(self, direction: Sequence[float], rgb: Sequence[float]) -> None:
        self.scene.add_directional_light(list(direction), list(rgb))

    def set_lighting(self, ambient: float, key: float, tint: Sequence[float], key_direction: Sequence[float] | None = None) -> None:
        self.scene.set_ambient_light([ambient * t for t in tint])
        self._key_light.color = [key * t for t in tint]
        if key_direction is not None and tuple(key_direction) != self._key_direction:
            self._key_direction = tuple(float(v) for v in key_direction)
            self.scene.remove_entity(self._key_light.entity)
            self._key_light = self._add_key_light(key_direction, [key * t for t in tint])

    def render_with_depth(self, camera: str, cell_from_camera: Pose, intrinsics: Intrinsics, window: PixelWindow,
                          depth: bool = True) -> tuple[NDArray[np.uint8], NDArray[np.float64] | None]:
        """The picture and, where asked, each pixel's depth along the optical axis in metres (the
        shader keeps whole millimetres: the middle of that millimetre)."""
        key = (camera, window.width, window.height)
        if key not in self._cameras:
            self._cameras[key] = self.scene.add_camera(f"{camera}-{window.width}x{window.height}", window.width, window.height, 0.5, 0.02, 5.0)
        cam = self._cameras[key]
        cam.set_focal_lengths(intrinsics.fx, intrinsics.fy)
        cam.set_principal_point(intrinsics.cx - window.x0, intrinsics.cy - window.y0)
        # OpenCV camera axes (x right, y down, z forward) -> SAPIEN's (x forward, y left, z up).
        r = cell_from_camera.rotation
        sapien_rotation = np.stack([r[:, 2], -r[:, 0], -r[:, 1]], axis=1)
        cam.set_entity_pose(_sapien_pose(Pose(cell_from_camera.position, sapien_rotation)))
        self.scene.update_render()
        cam.take_picture()
        rgba = cam.get_picture("Color")
        image = np.ascontiguousarray((np.clip(rgba[..., :3], 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8))
        if not depth:
            return image, None
        millimetres = -cam.get_picture("PositionSegmentation")[..., 2].astype(np.float64)
        return image, np.where(millimetres > 0, (millimetres + 0.5) * MM, 0.0)
