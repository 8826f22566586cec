//! `hand-agent urdf` parsed by urdf-rs: its forward kinematics give the model's fingertips
//! (p = Jq) at 1 000 random joint vectors within 1e-9 m, alone and on the Panda's flange.

use std::collections::HashMap;
use std::process::Command;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use tasks::{HandConfig, JOINT_COUNT};

const CONFIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../config");

fn urdf(args: &[&str]) -> urdf_rs::Robot {
    let out = Command::new(env!("CARGO_BIN_EXE_hand-agent"))
        .arg("urdf")
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    urdf_rs::read_from_string(&String::from_utf8(out.stdout).unwrap()).expect("urdf-rs parses it")
}

/// The pose of `link` in the root frame at joint values `q` (by joint name; mimics followed).
fn fk(robot: &urdf_rs::Robot, q: &HashMap<String, f64>, link: &str) -> Isometry3<f64> {
    let by_child: HashMap<&str, &urdf_rs::Joint> = robot
        .joints
        .iter()
        .map(|j| (j.child.link.as_str(), j))
        .collect();
    let mut t = Isometry3::identity();
    let mut at = link;
    while let Some(j) = by_child.get(at) {
        let o = &j.origin;
        let origin = Isometry3::from_parts(
            Translation3::new(o.xyz[0], o.xyz[1], o.xyz[2]),
            UnitQuaternion::from_euler_angles(o.rpy[0], o.rpy[1], o.rpy[2]),
        );
        let motion = match &j.joint_type {
            urdf_rs::JointType::Prismatic => {
                let v = match &j.mimic {
                    Some(m) => q[&m.joint] * m.multiplier.unwrap_or(1.0) + m.offset.unwrap_or(0.0),
                    None => q[&j.name],
                };
                let a = Vector3::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]);
                Isometry3::from_parts(Translation3::from(a * v), UnitQuaternion::identity())
            }
            urdf_rs::JointType::Fixed => Isometry3::identity(),
            other => panic!("unexpected joint type {other:?}"),
        };
        t = origin * motion * t;
        at = j.parent.link.as_str();
    }
    t
}

fn check(robot: &urdf_rs::Robot, base: Isometry3<f64>) {
    let cfg = HandConfig::load(format!("{CONFIG}/hands/left.toml")).unwrap();
    let spec = &cfg.spec;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut worst: f64 = 0.0;
    for _ in 0..1000 {
        let q: [f64; JOINT_COUNT] = std::array::from_fn(|j| {
            rng.random_range(spec.joints[j].min_mm..=spec.joints[j].max_mm)
        });
        let named: HashMap<String, f64> = spec
            .joints
            .iter()
            .map(|j| (j.name.clone(), q[j.index] / 1000.0))
            .collect();
        let model = tasks::hand::fingertips(&q);
        for (i, link) in tasks::urdf::TIP_LINKS.iter().enumerate() {
            let got = fk(robot, &named, link).translation.vector;
            let want = base * nalgebra::Point3::from(model[i] / 1000.0);
            worst = worst.max((got - want.coords).norm());
        }
    }
    assert!(worst < 1e-9, "worst fingertip error {worst:e} m");
}

#[test]
fn the_urdf_fingertips_are_the_models_within_a_nanometre() {
    let robot = urdf(&[]);
    let prismatic = robot
        .joints
        .iter()
        .filter(|j| matches!(j.joint_type, urdf_rs::JointType::Prismatic) && j.mimic.is_none())
        .count();
    assert_eq!(prismatic, 7, "seven actuated prismatic joints");
    // The limits are the config's, in m.
    let cfg = HandConfig::load(format!("{CONFIG}/hands/left.toml")).unwrap();
    for js in &cfg.spec.joints {
        let j = robot.joints.iter().find(|j| j.name == js.name).unwrap();
        assert!((j.limit.lower - js.min_mm / 1000.0).abs() < 1e-12);
        assert!((j.limit.upper - js.max_mm / 1000.0).abs() < 1e-12);
    }
    for tip in tasks::urdf::TIP_LINKS {
        let l = robot.links.iter().find(|l| l.name == tip).unwrap();
        assert!(matches!(
            l.visual[0].geometry,
            urdf_rs::Geometry::Box { .. }
        ));
        assert!(robot.links.iter().any(|l| l.name == format!("{tip}_pad")));
    }
    check(&robot, Isometry3::identity());
}

#[test]
fn on_the_panda_flange_the_fingertips_follow_the_embodiments_mount() {
    let robot = urdf(&["--mount", "panda"]);
    assert!(robot.links.iter().any(|l| l.name == "panda_link8"));
    let emb = arm_adapters::Embodiment::load(
        format!("{CONFIG}/embodiments/panda.toml"),
        &["left".to_string()],
    )
    .unwrap();
    check(&robot, emb.arms[0].mount);
}

#[test]
fn a_bad_mount_is_refused_with_its_reason() {
    let out = Command::new(env!("CARGO_BIN_EXE_hand-agent"))
        .args(["urdf", "--mount", "/nonexistent.toml"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--mount /nonexistent.toml"), "{err}");
}
