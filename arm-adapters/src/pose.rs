//! Rigid poses as written in config files (`xyz_m` plus `rpy_deg` or `quat_wxyz`) and as printed
//! (position in metres, quaternion w, x, y, z).

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// A pose in a config file. Rotation is roll-pitch-yaw in degrees (extrinsic x, y, z) or a
/// quaternion (w, x, y, z); neither means identity.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
pub struct PoseSpec {
    #[serde(default)]
    pub xyz_m: [f64; 3],
    #[serde(default)]
    pub rpy_deg: Option<[f64; 3]>,
    #[serde(default)]
    pub quat_wxyz: Option<[f64; 4]>,
}

impl PoseSpec {
    /// The pose, or a message if both rotations are given or the quaternion is degenerate.
    pub fn to_isometry(&self) -> Result<Isometry3<f64>, String> {
        let r = match (self.rpy_deg, self.quat_wxyz) {
            (Some(_), Some(_)) => return Err("give rpy_deg or quat_wxyz, not both".into()),
            (Some([r, p, y]), None) => {
                UnitQuaternion::from_euler_angles(r.to_radians(), p.to_radians(), y.to_radians())
            }
            (None, Some([w, x, y, z])) => quat(w, x, y, z)?,
            (None, None) => UnitQuaternion::identity(),
        };
        let [x, y, z] = self.xyz_m;
        Ok(Isometry3::from_parts(Translation3::new(x, y, z), r))
    }
}

/// A unit quaternion from w, x, y, z (normalised; refused if near zero).
pub fn quat(w: f64, x: f64, y: f64, z: f64) -> Result<UnitQuaternion<f64>, String> {
    let q = Quaternion::new(w, x, y, z);
    if q.norm().is_nan() || q.norm() <= 1e-6 {
        return Err(format!("quaternion ({w}, {x}, {y}, {z}) has no direction"));
    }
    Ok(UnitQuaternion::from_quaternion(q))
}

/// A pose for output: position in metres, quaternion w, x, y, z (w >= 0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PoseOut {
    pub position_m: [f64; 3],
    pub quat_wxyz: [f64; 4],
}

impl From<&Isometry3<f64>> for PoseOut {
    fn from(p: &Isometry3<f64>) -> Self {
        let t = p.translation.vector;
        let q = p.rotation.quaternion();
        let s = if q.w < 0.0 { -1.0 } else { 1.0 };
        PoseOut {
            position_m: [t.x, t.y, t.z],
            quat_wxyz: [s * q.w, s * q.i, s * q.j, s * q.k],
        }
    }
}

/// Parses `x,y,z,qw,qx,qy,qz`.
pub fn parse_pose(s: &str) -> Result<Isometry3<f64>, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>().map_err(|e| format!("`{x}`: {e}")))
        .collect::<Result<_, _>>()?;
    if v.len() != 7 {
        return Err(format!(
            "expected x,y,z,qw,qx,qy,qz (7 numbers), got {}",
            v.len()
        ));
    }
    Ok(Isometry3::from_parts(
        Translation3::new(v[0], v[1], v[2]),
        quat(v[3], v[4], v[5], v[6])?,
    ))
}

/// Position and orientation error between two poses: (metres, radians).
pub fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let dp = (a.translation.vector - b.translation.vector).norm();
    let dr = a.rotation.angle_to(&b.rotation);
    (dp, dr)
}

/// The 6-vector error that moves `from` toward `to`, in the base frame: (dp, rotation vector).
pub fn twist_error(from: &Isometry3<f64>, to: &Isometry3<f64>) -> nalgebra::Vector6<f64> {
    let dp: Vector3<f64> = to.translation.vector - from.translation.vector;
    let dr = (to.rotation * from.rotation.inverse()).scaled_axis();
    nalgebra::Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rpy_and_quaternion_agree_and_print_with_w_positive() {
        let a = PoseSpec {
            xyz_m: [0.1, 0.2, 0.3],
            rpy_deg: Some([0.0, 0.0, 90.0]),
            quat_wxyz: None,
        }
        .to_isometry()
        .unwrap();
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let b = parse_pose(&format!("0.1,0.2,0.3,{},0,0,{}", -h, -h)).unwrap();
        let (dp, dr) = pose_error(&a, &b);
        assert!(dp < 1e-12 && dr < 1e-9);
        let out = PoseOut::from(&b);
        assert!(out.quat_wxyz[0] > 0.0);
        assert!(parse_pose("1,2,3").is_err());
        assert!(parse_pose("0,0,0,0,0,0,0").is_err());
    }
}
