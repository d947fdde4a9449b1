"""The ArUco reference marker: its defaults, its placement in a field trial and the dictionary lookup.

One home for what both the simulator (the board texture of ``stability_nav.envs.world``) and the labeller
(``stability_nav.estimator.labels.aruco``) need, so neither imports the other.

* :data:`ARUCO_DICTIONARIES` - predefined dictionary names (the ``cv2.aruco.DICT_*`` constants), resolved
  with :func:`get_dictionary`; :func:`dictionary_size` gives the number of ids;
* :data:`DEFAULT_DICTIONARY`, :data:`DEFAULT_MARKER_ID`, :data:`DEFAULT_MARKER_SIZE_M` - the paper's marker;
* :class:`MarkerSpec` - a marker on a board facing the robot's start, with its texture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stability_nav.errors import ConfigError

#: Predefined ArUco / AprilTag dictionaries by name (the names of the ``cv2.aruco.DICT_*`` constants).
ARUCO_DICTIONARIES: tuple[str, ...] = (
    "DICT_4X4_50",
    "DICT_4X4_100",
    "DICT_4X4_250",
    "DICT_4X4_1000",
    "DICT_5X5_50",
    "DICT_5X5_100",
    "DICT_5X5_250",
    "DICT_5X5_1000",
    "DICT_6X6_50",
    "DICT_6X6_100",
    "DICT_6X6_250",
    "DICT_6X6_1000",
    "DICT_7X7_50",
    "DICT_7X7_100",
    "DICT_7X7_250",
    "DICT_7X7_1000",
    "DICT_ARUCO_ORIGINAL",
    "DICT_APRILTAG_16h5",
    "DICT_APRILTAG_25h9",
    "DICT_APRILTAG_36h10",
    "DICT_APRILTAG_36h11",
)

#: The paper's marker: dictionary, id and side of the black square (m).
DEFAULT_DICTIONARY = "DICT_6X6_250"
DEFAULT_MARKER_ID = 23
DEFAULT_MARKER_SIZE_M = 1.0


def get_dictionary(name: str):
    """Return the predefined ``cv2.aruco.Dictionary`` called ``name`` (e.g. ``"DICT_6X6_250"``).

    Raises:
        ConfigError: ``name`` is not one of :data:`ARUCO_DICTIONARIES`.
    """
    if name not in ARUCO_DICTIONARIES:
        raise ConfigError(
            f"Unknown ArUco dictionary {name!r}; use one of {', '.join(ARUCO_DICTIONARIES)} (--dictionary)."
        )
    import cv2  # imported on use: the core stays light for the command line

    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def dictionary_size(name: str) -> int:
    """Number of marker ids in dictionary ``name`` (valid ids are ``0 .. size-1``)."""
    return int(get_dictionary(name).bytesList.shape[0])


@dataclass(frozen=True)
class MarkerSpec:
    """An ArUco marker on a board facing the robot's start (the board's normal points along -x).

    Attributes:
        dictionary: cv2.aruco predefined dictionary name.
        marker_id: Marker id in that dictionary.
        size_m: Side of the black marker square (m); the paper's marker is 1 m.
        distance_m: Distance from the robot's start (base_link) to the board along x (m).
        center_height_m: Height of the marker centre above the start ground (m).
        margin_m: White quiet zone around the marker on the board (m).
    """

    dictionary: str = DEFAULT_DICTIONARY
    marker_id: int = DEFAULT_MARKER_ID
    size_m: float = DEFAULT_MARKER_SIZE_M
    distance_m: float = 12.0
    center_height_m: float = 0.7
    margin_m: float = 0.15

    @property
    def board_m(self) -> float:
        """Side of the board: marker plus margins (m)."""
        return self.size_m + 2 * self.margin_m

    @property
    def position_m(self) -> tuple[float, float, float]:
        """Marker centre in the world frame (m); the start pose is the origin."""
        return (self.distance_m, 0.0, self.center_height_m)

    def board_image(self, px_per_cell: int = 32) -> np.ndarray:
        """Board texture (H, W, 3) uint8 RGB: the marker with its white margin.

        Raises:
            ConfigError: Unknown dictionary or an id outside it.
        """
        import cv2

        d = get_dictionary(self.dictionary)
        cells = d.markerSize + 2
        if not 0 <= self.marker_id < d.bytesList.shape[0]:
            raise ConfigError(
                f"Marker id {self.marker_id} is outside {self.dictionary} (0..{d.bytesList.shape[0] - 1})."
            )
        side = cells * px_per_cell
        marker = cv2.aruco.generateImageMarker(d, self.marker_id, side, borderBits=1)
        pad = int(round(self.margin_m / self.size_m * side))
        board = cv2.copyMakeBorder(marker, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
        return np.repeat(board[:, :, None], 3, axis=2)


__all__ = [
    "ARUCO_DICTIONARIES",
    "DEFAULT_DICTIONARY",
    "DEFAULT_MARKER_ID",
    "DEFAULT_MARKER_SIZE_M",
    "MarkerSpec",
    "dictionary_size",
    "get_dictionary",
]
