"""Batched torch geometry: rotations, symmetry, 3D and 2D boxes (IoU, NMS), camera, 3D IoU, pose errors."""

from fsnet.geometry.boxes import (
    box_2d_from_mask,
    box_corners,
    box_corners_in_camera,
    box_edges,
    boxes_from_instance_mask,
    corner_signs,
    make_rt,
    project_box,
    transform_points,
)
from fsnet.geometry.boxes2d import batched_nms, box_iou, nms
from fsnet.geometry.camera import (
    depth_to_points,
    intrinsics_from_dict,
    intrinsics_matrix,
    nocs_real_intrinsics,
    project_points,
)
from fsnet.geometry.iou import MODES as IOU_MODES
from fsnet.geometry.iou import SYMMETRY_STEPS, iou_3d, y_rotations
from fsnet.geometry.pose_error import (
    add,
    add_s,
    nocs_pose_errors,
    remove_scale,
    rotation_error_deg,
    translation_error_cm,
)
from fsnet.geometry.rotation import (
    axis_angle_to_matrix,
    geodesic_angle,
    normalize_vectors,
    random_rotation,
    rotation_about_y,
    rotation_from_vectors,
    rotation_from_vectors_orthogonal,
    rotation_from_vectors_svd,
    rotation_to_vectors,
)
from fsnet.geometry.symmetry import (
    axis_vector,
    canonical_rotation_for_category,
    canonicalize_circular,
    canonicalize_rotation,
    n_fold_group,
    symmetric_about_y_mask,
    symmetry_vector_targets,
    two_axis_group,
)

__all__ = [name for name in dir() if not name.startswith("_")]
