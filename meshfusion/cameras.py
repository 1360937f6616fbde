"""Cameras of the toy world (toyworld.md "Cameras, light, background").

Frame: right-handed, y up, the object's front faces +z. Azimuth is measured from +z
towards +x, elevation from the xz-plane upwards. Cameras look at the origin with
up = +y and a vertical field of view of 40°. Camera space follows OpenGL: the camera
looks down its -z axis, +y is up, +x is right; image row 0 is the top row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

FOV_DEG = 40.0
DISTANCE_RANGE = (2.0, 2.6)
MEAN_DISTANCE = 0.5 * (DISTANCE_RANGE[0] + DISTANCE_RANGE[1])  # 2.3
ELEVATION_RANGE_DEG = (-10.0, 80.0)


@dataclass
class Cameras:
    azimuth_deg: torch.Tensor  # [B]
    elevation_deg: torch.Tensor  # [B]
    distance: torch.Tensor  # [B]
    fov_deg: float = FOV_DEG

    def __len__(self) -> int:
        return self.azimuth_deg.shape[0]

    @staticmethod
    def from_lists(azimuth_deg, elevation_deg, distance, fov_deg: float = FOV_DEG) -> "Cameras":
        f = lambda x: torch.as_tensor(x, dtype=torch.float32).reshape(-1)  # noqa: E731
        return Cameras(f(azimuth_deg), f(elevation_deg), f(distance), fov_deg)

    def positions(self) -> torch.Tensor:  # [B, 3]
        az = torch.deg2rad(self.azimuth_deg)
        el = torch.deg2rad(self.elevation_deg)
        return torch.stack(
            [torch.cos(el) * torch.sin(az), torch.sin(el), torch.cos(el) * torch.cos(az)], dim=-1
        ) * self.distance[:, None]

    def camera_to_world(self) -> torch.Tensor:  # [B, 4, 4]
        eye = self.positions()  # [B, 3]
        forward = -eye / eye.norm(dim=-1, keepdim=True)  # camera looks at the origin
        up = torch.tensor([0.0, 1.0, 0.0]).expand_as(forward)
        right = torch.linalg.cross(forward, up)
        right = right / right.norm(dim=-1, keepdim=True).clamp_min(1e-8)
        true_up = torch.linalg.cross(right, forward)
        c2w = torch.zeros(len(self), 4, 4)
        c2w[:, :3, 0] = right
        c2w[:, :3, 1] = true_up
        c2w[:, :3, 2] = -forward
        c2w[:, :3, 3] = eye
        c2w[:, 3, 3] = 1.0
        return c2w

    def world_to_camera(self) -> torch.Tensor:  # [B, 4, 4]
        return torch.linalg.inv(self.camera_to_world())

    def projection(self, near: float = 0.1, far: float = 10.0) -> torch.Tensor:  # [B, 4, 4]
        """OpenGL perspective projection for square images."""
        f = 1.0 / math.tan(math.radians(self.fov_deg) / 2)
        p = torch.zeros(4, 4)
        p[0, 0] = f
        p[1, 1] = f
        p[2, 2] = (far + near) / (near - far)
        p[2, 3] = 2 * far * near / (near - far)
        p[3, 2] = -1.0
        return p.expand(len(self), 4, 4).clone()

    def full_projection(self) -> torch.Tensor:  # [B, 4, 4] world -> clip
        return self.projection() @ self.world_to_camera()

    def rays(self, size: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Ray origins and unit directions through pixel centres: ([B, H, W, 3], [B, H, W, 3])."""
        tan = math.tan(math.radians(self.fov_deg) / 2)
        idx = (torch.arange(size, dtype=torch.float32) + 0.5) / size * 2 - 1  # [-1, 1]
        y, x = torch.meshgrid(-idx, idx, indexing="ij")  # row 0 at the top
        dirs_cam = torch.stack([x * tan, y * tan, -torch.ones_like(x)], dim=-1)  # [H, W, 3]
        c2w = self.camera_to_world()  # [B, 4, 4]
        dirs = torch.einsum("bij,hwj->bhwi", c2w[:, :3, :3], dirs_cam)
        dirs = dirs / dirs.norm(dim=-1, keepdim=True)
        origins = c2w[:, None, None, :3, 3].expand_as(dirs)
        return origins, dirs


def sample_cameras(
    n: int,
    generator: torch.Generator | None = None,
    distance_range: tuple[float, float] = DISTANCE_RANGE,
    elevation_range_deg: tuple[float, float] = ELEVATION_RANGE_DEG,
) -> Cameras:
    """Cameras drawn as toyworld.md says: distance U[2.0, 2.6], elevation U[-10°, 80°], azimuth U[0°, 360°)."""
    u = torch.rand(n, 3, generator=generator)
    return Cameras(
        azimuth_deg=u[:, 0] * 360.0,
        elevation_deg=elevation_range_deg[0] + u[:, 1] * (elevation_range_deg[1] - elevation_range_deg[0]),
        distance=distance_range[0] + u[:, 2] * (distance_range[1] - distance_range[0]),
    )


def coverage_cameras(azimuth_step_deg: float = 15.0, elevation_step_deg: float = 10.0) -> Cameras:
    """A grid over the whole camera distribution of ``sample_cameras``: every azimuth step, every
    elevation step from the lowest to the highest, at the nearest and the farthest distance (what
    the cameras of a run can see, for ``meshfusion.mesh.unseen_colours``)."""
    lo, hi = ELEVATION_RANGE_DEG
    azimuths = torch.arange(0.0, 360.0, azimuth_step_deg)
    elevations = torch.linspace(lo, hi, int(round((hi - lo) / elevation_step_deg)) + 1)
    a, e, d = torch.meshgrid(azimuths, elevations, torch.tensor(DISTANCE_RANGE), indexing="ij")
    return Cameras(a.reshape(-1), e.reshape(-1), d.reshape(-1))


def four_views(distance: float = 2.3, elevation_deg: float = 15.0) -> Cameras:
    """The preview cameras: front, side, back, overhead (DreamFusion's view words)."""
    return Cameras.from_lists([0.0, 90.0, 180.0, 0.0], [elevation_deg, elevation_deg, elevation_deg, 75.0], [distance] * 4)


BACKGROUND_MIN = 0.25  # darkest background grey (toyworld.md: U[0.25, 1.0])


def background_greys(n: int, brightest: float = 1.0, generator: torch.Generator | None = None) -> torch.Tensor:
    """[n] solid background greys drawn from U[0.25, brightest] (toyworld.md's range is brightest = 1.0)."""
    return BACKGROUND_MIN + (brightest - BACKGROUND_MIN) * torch.rand(n, generator=generator)


def light_directions(cameras: Cameras, generator: torch.Generator | None = None, max_angle_deg: float = 45.0) -> torch.Tensor:
    """Unit light directions [B, 3]: the direction towards the camera perturbed by up to ``max_angle_deg``."""
    to_cam = cameras.positions()
    to_cam = to_cam / to_cam.norm(dim=-1, keepdim=True)
    b = len(cameras)
    # A uniformly random direction inside the cone around to_cam.
    u = torch.rand(b, 2, generator=generator)
    cos_max = math.cos(math.radians(max_angle_deg))
    cos_t = 1 - u[:, 0] * (1 - cos_max)
    sin_t = torch.sqrt((1 - cos_t**2).clamp_min(0))
    phi = u[:, 1] * 2 * math.pi
    helper = torch.where(to_cam[:, 1:2].abs() < 0.9, torch.tensor([[0.0, 1.0, 0.0]]), torch.tensor([[1.0, 0.0, 0.0]]))
    e1 = torch.linalg.cross(to_cam, helper)
    e1 = e1 / e1.norm(dim=-1, keepdim=True)
    e2 = torch.linalg.cross(to_cam, e1)
    return cos_t[:, None] * to_cam + sin_t[:, None] * (torch.cos(phi)[:, None] * e1 + torch.sin(phi)[:, None] * e2)
