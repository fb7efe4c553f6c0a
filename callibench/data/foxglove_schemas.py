"""The Foxglove message schemas the CalliTraj profile uses, as JSON Schema.

Field names, types and required sets follow Foxglove's published schemas
(``@foxglove/schemas`` 2.x, ``jsonschema`` export) so that a log opens in
Foxglove as it is; ``validate-mcap`` in ``shared/tools`` checks messages against
the official copies. Also the project's own ``callitraj.Contact`` schema.
"""

from __future__ import annotations

import json
from typing import Any

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}


def _vector(title: str, keys: str, what: str) -> dict[str, Any]:
    return {
        "title": title,
        "type": "object",
        "properties": {k: {"type": "number", "description": f"{k} {what}"} for k in keys},
        "required": list(keys),
    }


POSE_IN_FRAME: dict[str, Any] = {
    "title": "foxglove.PoseInFrame",
    "description": "A timestamped pose for an object or reference frame in 3D space",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of pose"},
        "frame_id": {"type": "string", "description": "Frame of reference for pose position and orientation"},
        "pose": {
            "title": "foxglove.Pose",
            "description": "Pose in 3D space",
            "type": "object",
            "properties": {
                "position": _vector("foxglove.Vector3", "xyz", "component (m)"),
                "orientation": _vector("foxglove.Quaternion", "xyzw", "value"),
            },
            "required": ["position", "orientation"],
        },
    },
    "required": ["timestamp", "frame_id", "pose"],
}

COMPRESSED_IMAGE: dict[str, Any] = {
    "title": "foxglove.CompressedImage",
    "description": "A compressed image",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of image"},
        "frame_id": {"type": "string", "description": "Frame of reference for the image"},
        "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
        "format": {"type": "string", "description": "Image format: jpeg, png, webp, avif"},
    },
    "required": ["timestamp", "frame_id", "data", "format"],
}

CONTACT: dict[str, Any] = {
    "title": "callitraj.Contact",
    "description": "Whether the brush touches the paper at this pose (CalliTraj profile v1)",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of the pose it belongs to"},
        "contact": {"type": "boolean", "description": "True while the brush touches the paper"},
    },
    "required": ["timestamp", "contact"],
}


def schema_bytes(schema: dict[str, Any]) -> bytes:
    """Canonical bytes of a schema as stored in an MCAP Schema record."""
    return json.dumps(schema, sort_keys=True, separators=(",", ":")).encode()
