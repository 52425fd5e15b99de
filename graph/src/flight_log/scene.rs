//! What Foxglove's 3D panel draws from the log: the vehicle's and the reference's poses as
//! `foxglove.FrameTransform`s, and the scene (the vehicle and the landing pad) as a
//! `foxglove.SceneUpdate`, with the Foxglove SDK's own schemas.

use super::*;

/// A well-known Foxglove message's schema (the SDK's own FileDescriptorSet).
pub(super) fn foxglove_schema<T: Encode>() -> Schema {
    T::get_schema().expect("the SDK's well-known messages have a schema")
}

/// `world` to `body` at simulated time `t` for a state in `State::to_array` order: the
/// position, and the Z-Y-X Euler angles (psi, theta, phi: docs/model.md §3) as a quaternion.
pub(super) fn body_transform(t: f64, state: &[f64; 12]) -> FrameTransform {
    pose_transform(t, "body", &[state[0], state[1], state[2], state[6], state[7], state[8]])
}

/// `world` to `child` at simulated time `t` for a pose x, y, z, phi, theta, psi.
pub(super) fn pose_transform(t: f64, child: &str, pose: &[f64; 6]) -> FrameTransform {
    let (phi, theta, psi) = (pose[3] / 2.0, pose[4] / 2.0, pose[5] / 2.0);
    let (sr, cr, sp, cp, sy, cy) = (phi.sin(), phi.cos(), theta.sin(), theta.cos(), psi.sin(), psi.cos());
    FrameTransform {
        timestamp: Some(timestamp(t)),
        parent_frame_id: "world".into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 { x: pose[0], y: pose[1], z: pose[2] }),
        rotation: Some(Quaternion {
            x: sr * cp * cy - cr * sp * sy,
            y: cr * sp * cy + sr * cp * sy,
            z: cr * cp * sy - sr * sp * cy,
            w: cr * cp * cy + sr * sp * sy,
        }),
    }
}

/// Simulated time `t`, s, as Foxglove's time (whole seconds saturate at `u32::MAX`).
pub(super) fn timestamp(t: f64) -> Timestamp {
    let ns = nanoseconds(t);
    Timestamp::new(u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX), (ns % 1_000_000_000) as u32)
}

/// The scene at simulated time `t`: the vehicle, locked to `body` (two crossed arms of
/// 2 `arm_length` and a rotor disc at each end), and the landing pad on the ground in `world`
/// at `pad`. A lifetime of zero keeps each until the next update replaces it.
pub(super) fn scene_update(t: f64, arm_length: f64, pad: [f64; 2]) -> SceneUpdate {
    let pose = |[x, y, z]: [f64; 3]| {
        Some(Pose { position: Some(Vector3 { x, y, z }), orientation: Some(Quaternion { w: 1.0, ..Quaternion::default() }) })
    };
    let size = |[x, y, z]: [f64; 3]| Some(Vector3 { x, y, z });
    let color = |[r, g, b, a]: [f64; 4]| Some(Color { r, g, b, a });
    let cube = |position, extent, rgba| CubePrimitive { pose: pose(position), size: size(extent), color: color(rgba) };
    let cylinder = |position, extent, rgba| CylinderPrimitive {
        pose: pose(position),
        size: size(extent),
        bottom_scale: 1.0,
        top_scale: 1.0,
        color: color(rgba),
    };
    let (arm, rotor) = ([0.2, 0.2, 0.25, 1.0], [0.1, 0.45, 0.9, 0.7]);
    let span = 2.0 * arm_length;
    let rotors = [[arm_length, 0.0], [0.0, arm_length], [-arm_length, 0.0], [0.0, -arm_length]]
        .iter()
        .map(|[x, y]| cylinder([*x, *y, 0.02], [0.8 * arm_length, 0.8 * arm_length, 0.01], rotor))
        .collect();
    let entity = |frame: &str, id: &str, cubes, cylinders| SceneEntity {
        timestamp: Some(timestamp(t)),
        frame_id: frame.into(),
        id: id.into(),
        lifetime: Some(Duration::default()),
        frame_locked: true,
        cubes,
        cylinders,
        ..SceneEntity::default()
    };
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![
            entity("body", "vehicle", vec![cube([0.0; 3], [span, 0.03, 0.02], arm), cube([0.0; 3], [0.03, span, 0.02], arm)], rotors),
            entity("world", "landing pad", Vec::new(), vec![cylinder([pad[0], pad[1], 0.0], [1.0, 1.0, 0.01], [0.95, 0.6, 0.1, 0.8])]),
        ],
    }
}
