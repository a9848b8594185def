"""Write the bundled example log ``examples/tabletop_log``: a box and a cylinder on a table seen
from two head-camera viewpoints (noise-free, with instance masks and ground-truth meshes).

    python examples/make_tabletop_log.py examples/tabletop_log
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import open3d as o3d

from clasp_perception.io.log_v1 import LogWriter
from clasp_perception.simulation.tabletop import DEFAULT_CAMERA, box_and_cylinder_scene, head_camera_pose

VIEWS = [(45.0, 0.0), (35.0, 30.0)]  # (elevation, azimuth) in degrees


def main(out: str) -> None:
    scene = box_and_cylinder_scene()
    with LogWriter(out, DEFAULT_CAMERA, head_camera_pose()) as writer, tempfile.TemporaryDirectory() as tmp:
        for index, (elevation, azimuth) in enumerate(VIEWS):
            pose = head_camera_pose(elevation_deg=elevation, azimuth_deg=azimuth)
            writer.add_frame(scene.render(DEFAULT_CAMERA, pose, t=float(index), index=index), write_pose=True)
        objects, files = [], {}
        for obj in scene.objects:
            mesh_file = Path(tmp) / f"{obj.name}.ply"
            o3d.io.write_triangle_mesh(str(mesh_file), obj.mesh)
            files[mesh_file.name] = mesh_file
            identity = [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]
            objects.append(
                {
                    "id": obj.label,
                    "name": obj.name,
                    "class": obj.object_class,
                    "mesh": mesh_file.name,
                    "T_world_object": identity,
                }
            )
        writer.add_groundtruth(objects, files)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "examples/tabletop_log")
