"""rosbags typestore with the project's messages registered from their .msg text (reused by all)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

HAND_SKELETON = "apr_msgs/msg/HandSkeleton"
STRING = "std_msgs/msg/String"
_SOURCE_MSG_DIR = Path(__file__).resolve().parents[2] / "apr_msgs" / "msg"


def msg_text(name: str = "HandSkeleton") -> str:
    """The installed apr_msgs .msg definition (falls back to the source tree)."""
    try:
        from ament_index_python.packages import get_package_share_directory

        path = Path(get_package_share_directory("apr_msgs")) / "msg" / f"{name}.msg"
        if path.is_file():
            return path.read_text()
    except (ImportError, LookupError, ValueError):
        pass
    return (_SOURCE_MSG_DIR / f"{name}.msg").read_text()


@lru_cache(maxsize=1)
def typestore() -> Typestore:
    """ROS 2 Jazzy typestore plus apr_msgs/msg/HandSkeleton."""
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(msg_text("HandSkeleton"), HAND_SKELETON))
    return store
