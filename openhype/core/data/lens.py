"""A captured camera's lens (a COLMAP camera model) and its undistortion into a pinhole camera, through pycolmap.

Convention: a `Lens` is a COLMAP camera model: its name, the image size and the parameters in COLMAP's order
(focal lengths and principal point, then the distortion; `pycolmap.Camera.params_info` names them), pixel
centres at +0.5 as in COLMAP and the project. The loaders map nerfstudio / instant-ngp cameras onto these models.
A lens undistorts into a pinhole camera of the same size whose view is the largest rectangle of valid pixels
(every pinhole pixel sees the captured image, so no blank border enters training or evaluation; COLMAP's
undistorter with blank_pixels = 0, kept at the captured size, so the focal lengths change a little).
The remap table (pinhole pixel -> captured pixel, pycolmap's `img_from_cam`) is built once per distinct lens in
a process (an LRU cache) and applied on each read by `cv2.remap` (bilinear). Undistorted images are not written
to disk: per 1080x1920 image the remap costs 13 ms against 55 ms to decode its JPEG (0.14 s per lens for the
table), and every stage reads an image about once, so a cache of PNGs would read slower than the source.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from openhype.core.data.colmap_files import PARAMETERS_BY_NAME
from openhype.core.errors import InputError

PINHOLE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE")
DISTORTED_MODELS = ("SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV", "OPENCV_FISHEYE", "SIMPLE_RADIAL_FISHEYE",
                    "RADIAL_FISHEYE")
SUPPORTED_MODELS = PINHOLE_MODELS + DISTORTED_MODELS
_BORDER_SAMPLES = 512  # points per image side when finding the valid rectangle
_TABLES_CACHED = 8  # remap tables kept per process (12 MB each at 1080x1920)


@dataclasses.dataclass(frozen=True)
class Lens:
    model: str
    width: int
    height: int
    params: tuple[float, ...]

    @staticmethod
    def checked(model: str, width: int, height: int, params, where: str) -> Lens:
        """A `Lens`, or `InputError` naming `where` for an unsupported model, a wrong parameter count or
        intrinsics that are not positive."""
        if model not in SUPPORTED_MODELS:
            raise InputError(f"{where}: camera model {model} is not supported (supported: "
                             f"{', '.join(SUPPORTED_MODELS)})")
        values = tuple(float(v) for v in params)
        if len(values) != PARAMETERS_BY_NAME[model]:
            raise InputError(f"{where}: a {model} camera has {PARAMETERS_BY_NAME[model]} parameters, got {len(values)}")
        lens = Lens(model, int(width), int(height), values)
        camera = lens.camera()
        if not (np.isfinite(values).all() and camera.focal_length_x > 0 and camera.focal_length_y > 0
                and width > 0 and height > 0):
            raise InputError(f"{where}: invalid intrinsics (f={camera.focal_length_x}, {camera.focal_length_y}, "
                             f"size {width}x{height})")
        try:
            lens.pinhole()
        except InputError as error:
            raise InputError(f"{where}: {model} camera {list(values)}: {error}") from None
        return lens

    def camera(self):
        """This lens as a `pycolmap.Camera`."""
        import pycolmap

        return pycolmap.Camera(model=self.model, width=self.width, height=self.height, params=list(self.params))

    @property
    def distortion(self) -> dict[str, float]:
        """The distortion parameters by COLMAP's names (k1, p1, ...); empty for a pinhole model."""
        camera = self.camera()
        names = [name.strip() for name in camera.params_info.split(",")]
        return {names[i]: self.params[i] for i in camera.extra_params_idxs()}

    @property
    def distorted(self) -> bool:
        return any(value != 0 for value in self.distortion.values())

    def scaled(self, factor: int) -> Lens:
        """The lens of the image downscaled `factor` times (nerfstudio's images_N: size floor(w / N), focal lengths
        and principal point divided by N, distortion unchanged)."""
        camera = self.camera()
        params = list(self.params)
        for index in [*camera.focal_length_idxs(), *camera.principal_point_idxs()]:
            params[index] /= factor
        return Lens(self.model, self.width // factor, self.height // factor, tuple(params))

    def pinhole(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) of the pinhole camera this lens undistorts into (the lens's own for no distortion)."""
        return _pinhole(self)


def _border(width: int, height: int) -> dict[str, np.ndarray]:
    """Pixel coordinates (N, 2) along each side of a width x height image, at its outer edge."""
    along_x = np.linspace(0.0, width, _BORDER_SAMPLES)
    along_y = np.linspace(0.0, height, _BORDER_SAMPLES)
    return {"left": np.stack([np.zeros_like(along_y), along_y], 1),
            "right": np.stack([np.full_like(along_y, width), along_y], 1),
            "top": np.stack([along_x, np.zeros_like(along_x)], 1),
            "bottom": np.stack([along_x, np.full_like(along_x, height)], 1)}


@functools.lru_cache(maxsize=256)
def _pinhole(lens: Lens) -> tuple[float, float, float, float]:
    camera = lens.camera()
    if not lens.distorted:
        return (float(camera.focal_length_x), float(camera.focal_length_y), float(camera.principal_point_x),
                float(camera.principal_point_y))
    # The captured image's border, undistorted onto the normalised plane: the inner rectangle it encloses.
    sides = {name: np.asarray(camera.cam_from_img(points), dtype=np.float64)
             for name, points in _border(lens.width, lens.height).items()}
    if not all(np.isfinite(side).all() for side in sides.values()):
        raise InputError("the distortion cannot be inverted at the image border (not a lens of this image size)")
    left, right = sides["left"][:, 0].max(), sides["right"][:, 0].min()
    top, bottom = sides["top"][:, 1].max(), sides["bottom"][:, 1].min()
    if not (right > left and bottom > top):
        raise InputError("the undistorted image has no rectangle of captured pixels")
    fx, fy = lens.width / (right - left), lens.height / (bottom - top)
    return float(fx), float(fy), float(-left * fx), float(-top * fy)


@functools.lru_cache(maxsize=_TABLES_CACHED)
def _tables(lens: Lens) -> tuple[np.ndarray, np.ndarray]:
    """cv2's fixed-point remap tables from the pinhole image to the captured one."""
    import cv2

    fx, fy, cx, cy = lens.pinhole()
    u, v = np.meshgrid(np.arange(lens.width) + 0.5, np.arange(lens.height) + 0.5)
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1).reshape(-1, 3)
    source = np.asarray(lens.camera().img_from_cam(rays), dtype=np.float64) - 0.5  # cv2: pixel centres at 0
    map_x = source[:, 0].reshape(lens.height, lens.width).astype(np.float32)
    map_y = source[:, 1].reshape(lens.height, lens.width).astype(np.float32)
    return cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)


def undistort(image: np.ndarray, lens: Lens) -> np.ndarray:
    """`image (H, W, C)` captured through `lens` as seen by its pinhole camera (`lens.pinhole()`), same shape."""
    if not lens.distorted:
        return image
    import cv2

    map_xy, map_fraction = _tables(lens)
    return cv2.remap(image, map_xy, map_fraction, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
