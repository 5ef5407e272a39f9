"""Block and tag geometry shared by the simulator (textures) and perception (poses).

Every block face carries a tag36h11 tag, id = 6 * block + face (DESIGN section 1). Faces in
the block frame: 0 +z, 1 -z, 2 +x, 3 -x, 4 +y, 5 -y. A tag frame has its origin at the face
centre, z out of the face, x to the right and y up in the tag image (OpenCV's marker axes:
corners top-left, top-right, bottom-right, bottom-left at (-s/2, s/2), (s/2, s/2),
(s/2, -s/2), (-s/2, -s/2)). The block centre is half a block behind the tag along -z.
"""

from __future__ import annotations

import math

import numpy as np

FACES = 6
STATIC_BLOCKS = range(0, 8)  # blue 0-3, red 4-7
DYNAMIC_BLOCKS = range(8, 16)

# Columns: the tag's x, y, z axes expressed in the block frame, per face.
_FACE_AXES = (
    ((1, 0, 0), (0, 1, 0), (0, 0, 1)),  # 0: +z
    ((1, 0, 0), (0, -1, 0), (0, 0, -1)),  # 1: -z
    ((0, 1, 0), (0, 0, 1), (1, 0, 0)),  # 2: +x
    ((0, -1, 0), (0, 0, 1), (-1, 0, 0)),  # 3: -x
    ((-1, 0, 0), (0, 0, 1), (0, 1, 0)),  # 4: +y
    ((1, 0, 0), (0, 0, 1), (0, -1, 0)),  # 5: -y
)


def T_block_tag(face: int, block_size: float = 0.05) -> np.ndarray:
    """Pose of face `face`'s tag in the block frame, (4, 4)."""
    x, y, z = (np.array(v, dtype=float) for v in _FACE_AXES[face])
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = x, y, z
    T[:3, 3] = z * block_size / 2
    return T


def tag_id(block: int, face: int) -> int:
    return FACES * block + face


def block_of(tag: int) -> tuple[int, int]:
    """(block, face) of a tag id."""
    return divmod(int(tag), FACES)


def block_name(block: int) -> str:
    """The course's detection name: cube3_static, cube9_dynamic."""
    kind = "dynamic" if block in DYNAMIC_BLOCKS else "static"
    return f"cube{block}_{kind}"


def team_static_blocks(team: str) -> range:
    return range(0, 4) if team == "blue" else range(4, 8)


def aruco_dictionary():
    import cv2

    return cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)


def face_image(tag: int, cell_px: int = 40, tag_size: float = 0.03773, face_size: float = 0.05):
    """A face texture: the tag's black square, tag_size wide, centred on a white face_size face.

    The tag is 8 x 8 cells (tag36h11 with its black border) of cell_px pixels; the face is sized
    so that the tag-to-face ratio is right to < 0.1%. Returns (P, P) uint8; image right is the
    tag's +x, image up its +y.
    """
    import cv2

    inner = 8 * cell_px
    pixels = int(round(inner * face_size / tag_size))
    pixels += (pixels - inner) % 2  # an even margin keeps the tag centred
    marker = cv2.aruco.generateImageMarker(aruco_dictionary(), int(tag), inner, borderBits=1)
    img = np.full((pixels, pixels), 255, np.uint8)
    o = (pixels - inner) // 2
    img[o : o + inner, o : o + inner] = marker
    return img


def mounted(face: np.ndarray, dx: float, dy: float, dtheta: float, face_size: float):
    """A face texture with its tag printed off centre: moved dx along the tag's +x (image
    right) and dy along +y (image up) [m], turned dtheta [rad] about the tag's +z (counter-
    clockwise as seen on the face); the face around it stays white."""
    import cv2

    P = face.shape[0]
    px_per_m = P / face_size
    M = cv2.getRotationMatrix2D(((P - 1) / 2, (P - 1) / 2), math.degrees(dtheta), 1.0)
    M[0, 2] += dx * px_per_m
    M[1, 2] -= dy * px_per_m
    return cv2.warpAffine(face, M, (P, P), flags=cv2.INTER_LINEAR, borderValue=255)
