"""Scene loading: nerfstudio transforms.json, COLMAP models and the project's synthetic scenes.

`load_scene(path) -> Scene`; cameras are `representations.base.Camera` in the OpenCV convention.
"""

from openhype.core.data.loader import load_scene
from openhype.core.data.scene import Frame, Scene
from openhype.core.data.synthetic_info import PromptAnnotation, SyntheticInfo
from openhype.core.data.synthetic_schema import GroupInfo, ObjectInfo, PartInfo

__all__ = ["Frame", "GroupInfo", "ObjectInfo", "PartInfo", "PromptAnnotation", "Scene",
           "SyntheticInfo", "load_scene"]
