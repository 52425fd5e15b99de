//! What Foxglove's 3D panel draws from the log: the vehicle's and the reference's poses as
//! `foxglove.FrameTransform`s, the scene (the vehicle and the landing pad) as a
//! `foxglove.SceneUpdate`, the vehicle's trail as a `foxglove.PosesInFrame` and the reference path
//! as a `foxglove.SceneUpdate` line strip ([`Trail`]), with the Foxglove SDK's own schemas.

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
    let (arm, rotor, front) = ([0.2, 0.2, 0.25, 1.0], [0.1, 0.45, 0.9, 0.7], [0.9, 0.15, 0.1, 1.0]);
    let span = 2.0 * arm_length;
    // The front: a red arrow along body +x (rotor 1's arm, docs/model.md §1), just above
    // the arms so that they do not hide it, its head beyond the rotor disc's edge.
    let front_arrow = ArrowPrimitive {
        pose: pose([0.0, 0.0, 0.03]),
        shaft_length: arm_length,
        shaft_diameter: 0.02,
        head_length: 0.4 * arm_length,
        head_diameter: 0.06,
        color: color(front),
    };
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
    let vehicle = SceneEntity {
        arrows: vec![front_arrow],
        ..entity("body", "vehicle", vec![cube([0.0; 3], [span, 0.03, 0.02], arm), cube([0.0; 3], [0.03, span, 0.02], arm)], rotors)
    };
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![
            vehicle,
            entity("world", "landing pad", Vec::new(), vec![cylinder([pad[0], pad[1], 0.0], [1.0, 1.0, 0.01], [0.95, 0.6, 0.1, 0.8])]),
        ],
    }
}

/// A path Foxglove's 3D panel draws as the flight goes (the vehicle's trail, the reference path):
/// a point kept every [`TRAIL_SPACING`] of simulated time and the latest point after them, and a
/// message due every [`TRAIL_PERIOD`]. At [`TRAIL_POSES`] kept points every other one is dropped
/// and the spacing doubles: the path spans the whole flight and its message stays bounded, and
/// with it the writer's buffers.
pub(super) struct Trail<T> {
    /// The points kept, oldest first, then the latest if it was not kept.
    points: Vec<T>,
    /// The last of `points` is the latest point, not a kept one.
    latest_not_kept: bool,
    spacing_ns: u64,
    last_kept_ns: Option<u64>,
    /// The log time of the latest point.
    latest_ns: Option<u64>,
    last_sent_ns: Option<u64>,
}

impl<T: Clone> Trail<T> {
    pub(super) fn new() -> Self {
        Self {
            points: Vec::with_capacity(TRAIL_POSES + 1),
            latest_not_kept: false,
            spacing_ns: nanoseconds(TRAIL_SPACING),
            last_kept_ns: None,
            latest_ns: None,
            last_sent_ns: None,
        }
    }

    /// The point at log time `log_time` (ns of simulated time); whether a message is due. A point
    /// older than the latest (a sample written after its tick) is left out: the path never runs
    /// back in time, nor does its topic's log time.
    pub(super) fn add(&mut self, log_time: u64, point: T) -> bool {
        if self.latest_ns.is_some_and(|latest| log_time < latest) {
            return false;
        }
        self.latest_ns = Some(log_time);
        if self.latest_not_kept {
            self.points.pop();
        }
        let keep = self.last_kept_ns.is_none_or(|last| log_time >= last.saturating_add(self.spacing_ns));
        if keep && self.points.len() == TRAIL_POSES {
            let mut index = 0;
            self.points.retain(|_| {
                index += 1;
                index % 2 == 1
            });
            self.spacing_ns = self.spacing_ns.saturating_mul(2);
        }
        self.points.push(point);
        self.latest_not_kept = !keep;
        if keep {
            self.last_kept_ns = Some(log_time);
        }
        let due = self.last_sent_ns.is_none_or(|last| log_time >= last.saturating_add(nanoseconds(TRAIL_PERIOD)));
        if due {
            self.last_sent_ns = Some(log_time);
        }
        due
    }

    /// The points to draw: every one kept, then the latest.
    pub(super) fn points(&self) -> &[T] {
        &self.points
    }
}

/// The body's pose in `world` as a transform gives it.
pub(super) fn pose_of(transform: &FrameTransform) -> Pose {
    Pose { position: transform.translation, orientation: transform.rotation }
}

/// The vehicle's trail at simulated time `t`: its body poses in `world`.
pub(super) fn trail_message(t: f64, poses: &[Pose]) -> PosesInFrame {
    PosesInFrame { timestamp: Some(timestamp(t)), frame_id: "world".into(), poses: poses.to_vec() }
}

/// The reference path at simulated time `t`: one line strip in `world` through `points`, two
/// pixels wide at any zoom, in green (the grid is blue, the layout draws the trail in orange).
pub(super) fn reference_path_message(t: f64, points: &[Point3]) -> SceneUpdate {
    let line = LinePrimitive {
        r#type: line_primitive::Type::LineStrip as i32,
        pose: Some(Pose { position: Some(Vector3::default()), orientation: Some(Quaternion { w: 1.0, ..Quaternion::default() }) }),
        thickness: 2.0,
        scale_invariant: true,
        points: points.to_vec(),
        color: Some(Color { r: 0.2, g: 0.8, b: 0.3, a: 1.0 }),
        ..LinePrimitive::default()
    };
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![SceneEntity {
            timestamp: Some(timestamp(t)),
            frame_id: "world".into(),
            id: "reference path".into(),
            lifetime: Some(Duration::default()),
            frame_locked: true,
            lines: vec![line],
            ..SceneEntity::default()
        }],
    }
}
