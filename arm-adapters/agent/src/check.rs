//! `arm-agent check --backend franka:<host>`: the first command a lab runs at a new arm. It
//! connects, reads one state and prints the robot's mode, FCI version, errors and joint
//! positions against the embodiment's limits, and says what to do about what stops it moving.
//! Nothing moves.

use std::fmt::Write as _;

use arm_adapters::Arm;
use franka::{FciVersion, RobotMode};

use crate::franka::{connect_robot, ConnectError, DOF};

/// How far (m) the embodiment's flange may be from the robot's own.
pub const FLANGE_TOLERANCE_M: f64 = 0.002;

/// What the check found.
#[derive(Debug, Clone)]
pub struct Report {
    pub text: String,
    /// The arm can take a motion now (idle, no errors, every joint inside its limits).
    pub ready: bool,
}

/// Connects to `spec`'s robot and reports; `arm` (from an embodiment) gives the limits to read
/// the joints against.
pub fn check(
    spec: &protocol::deploy::FrankaSpec,
    arm: Option<&Arm>,
) -> Result<Report, ConnectError> {
    let (robot, s) = connect_robot(spec)?;
    let mut text = String::new();
    let mut ready = true;
    let fci = match robot.fci_version() {
        FciVersion::V10 => "10 (FR3)",
        FciVersion::V5 => "5 (Panda/FER)",
    };
    let _ = writeln!(
        text,
        "franka:{}: FCI v{fci}, server version {}",
        spec.host,
        robot.server_version()
    );
    let _ = writeln!(text, "mode: {}", s.robot_mode);
    let advice = match s.robot_mode {
        RobotMode::Idle => None,
        RobotMode::Move => Some("another client is moving the robot: stop it first"),
        RobotMode::Guiding => Some("the robot is in hand-guiding: release the guiding button"),
        RobotMode::Reflex => Some(
            "the robot stopped on a reflex: clear it with the agent's `reset` (Franka's \
             automatic error recovery) or in Desk, once the cause is gone",
        ),
        RobotMode::UserStopped => Some(
            "the user stop is pressed: release the external enabling device (the robot's brakes \
             stay locked until then)",
        ),
        RobotMode::AutomaticErrorRecovery => Some("an error recovery is running: wait for it"),
        RobotMode::Other => Some("the robot is in a mode FCI cannot move: open Desk"),
    };
    if let Some(a) = advice {
        ready = false;
        let _ = writeln!(text, "  -> {a}");
    }
    let errors = s.current_errors.names();
    if errors.is_empty() {
        let _ = writeln!(text, "errors: none");
    } else {
        ready = false;
        let _ = writeln!(text, "errors: {}", errors.join(", "));
    }
    let last = s.last_motion_errors.names();
    if !last.is_empty() {
        let _ = writeln!(text, "last motion's errors: {}", last.join(", "));
    }
    let _ = writeln!(text, "joints (rad):");
    for j in 0..DOF {
        let q = s.q[j];
        match arm.and_then(|a| a.chain.joints.get(j)) {
            Some(l) => {
                let inside = (l.min..=l.max).contains(&q);
                let margin = (q - l.min).min(l.max - q);
                if !inside {
                    ready = false;
                }
                let _ = writeln!(
                    text,
                    "  {:<14} {q:+.4}  limits [{:+.4}, {:+.4}]  {}",
                    l.name,
                    l.min,
                    l.max,
                    if inside {
                        format!("margin {margin:.4}")
                    } else {
                        "OUTSIDE: move it back by hand-guiding".to_string()
                    }
                );
            }
            None => {
                let _ = writeln!(text, "  joint{}         {q:+.4}", j + 1);
            }
        }
    }
    // The flange as the robot reports it (O_T_EE with its F_T_EE undone) against the
    // embodiment's kinematics at the same joints: a wrong chain shows here before it moves.
    let o_t_ee = nalgebra::Matrix4::from_column_slice(&s.O_T_EE);
    let f_t_ee = nalgebra::Matrix4::from_column_slice(&s.F_T_EE);
    if let Some(o_t_f) = f_t_ee.try_inverse().map(|inv| o_t_ee * inv) {
        let robot = [o_t_f[(0, 3)], o_t_f[(1, 3)], o_t_f[(2, 3)]];
        let _ = writeln!(
            text,
            "flange (robot base frame, m): [{:.4}, {:.4}, {:.4}]",
            robot[0], robot[1], robot[2]
        );
        if let Some(a) = arm.filter(|a| a.chain.dof() == DOF) {
            let p = a.chain.fk(&s.q).translation.vector;
            let d =
                ((p.x - robot[0]).powi(2) + (p.y - robot[1]).powi(2) + (p.z - robot[2]).powi(2))
                    .sqrt();
            let _ = writeln!(
                text,
                "flange (embodiment `{}`, m): [{:.4}, {:.4}, {:.4}]: {:.1} mm from the robot's",
                a.name,
                p.x,
                p.y,
                p.z,
                d * 1000.0
            );
            if d > FLANGE_TOLERANCE_M {
                // Not a reason to refuse motion (joints are what the agent commands), but a
                // reason to look: Cartesian targets would be off by this much.
                let mut bare = a.chain.clone();
                bare.tool = nalgebra::Isometry3::identity();
                let j7 = bare.fk(&s.q).translation.vector;
                let d7 = ((j7.x - robot[0]).powi(2)
                    + (j7.y - robot[1]).powi(2)
                    + (j7.z - robot[2]).powi(2))
                .sqrt();
                let why = if d7 <= FLANGE_TOLERANCE_M {
                    "warning: the robot's pose is the embodiment's joint-7 frame, without the \
                     flange offset (franka-sim's MJCF model reports it so; on a real robot check \
                     F_T_EE/NE_T_EE in Desk)"
                } else {
                    "warning: the embodiment's kinematics do not match this robot: check its DH \
                     table, flange and the end effector set in Desk"
                };
                let _ = writeln!(text, "  -> {why}");
            }
        }
    }
    if let Some(a) = arm {
        if a.chain.dof() != DOF {
            ready = false;
            let _ = writeln!(
                text,
                "the embodiment's arm `{}` has {} joints; a Franka has 7",
                a.name,
                a.chain.dof()
            );
        }
    }
    let _ = writeln!(
        text,
        "{}",
        if ready {
            "ready: the arm can take a motion"
        } else {
            "not ready: see above"
        }
    );
    Ok(Report { text, ready })
}
