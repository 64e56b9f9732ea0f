//! `/tf` of `pignav process`: the tool's frame `pig` in `launch_enu` (ENU at
//! the launch point, the frame of `/nav/pose`) as a `foxglove.FrameTransform`
//! per `/nav/pose` epoch, so 3-D viewers can place and follow the tool.

use foxglove::messages::{FrameTransform, Quaternion, Timestamp, Vector3};

pub const TF_TOPIC: &str = "/tf";
pub const PARENT_FRAME: &str = "launch_enu";
pub const CHILD_FRAME: &str = "pig";

/// The transform launch_enu → pig: the tool's position in launch ENU, m, and
/// the rotation of its body (FLU) axes into launch ENU.
pub fn frame_transform(
    t_ns: u64,
    position_enu_m: nalgebra::Vector3<f64>,
    q: &nalgebra::Quaternion<f64>,
) -> FrameTransform {
    FrameTransform {
        timestamp: Some(Timestamp::new(
            (t_ns / 1_000_000_000) as u32,
            (t_ns % 1_000_000_000) as u32,
        )),
        parent_frame_id: PARENT_FRAME.into(),
        child_frame_id: CHILD_FRAME.into(),
        translation: Some(Vector3 {
            x: position_enu_m.x,
            y: position_enu_m.y,
            z: position_enu_m.z,
        }),
        rotation: Some(Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }),
    }
}
