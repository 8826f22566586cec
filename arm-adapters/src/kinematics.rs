//! Serial-chain kinematics with nalgebra: forward kinematics, the geometric Jacobian, a damped
//! least-squares (Levenberg-Marquardt) inverse kinematics that respects joint limits and tries
//! several seeds (the reference configuration first, so the answer stays near it), a reach check
//! that says why a pose is refused, and joint-space trajectories within the velocity limits.
//!
//! A chain is a list of revolute joints, each a fixed transform from the previous frame followed
//! by a rotation about a unit axis, then a fixed tool (flange) transform. Modified DH rows and
//! URDF-style joint lists both reduce to this (see `embodiment`).

use nalgebra::{Isometry3, Matrix6, SMatrix, Unit, UnitQuaternion, Vector3, Vector6};

use crate::pose::{pose_error, twist_error};

/// One revolute joint.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    pub name: String,
    /// From the previous joint's frame (or the base) to this joint's frame at q = 0.
    pub fixed: Isometry3<f64>,
    pub axis: Unit<Vector3<f64>>,
    pub min: f64,
    pub max: f64,
    pub max_velocity: f64,
    /// rad/s², where the embodiment gives it (checked on every trajectory an arm follows).
    pub max_acceleration: Option<f64>,
    /// rad/s³, where the embodiment gives it.
    pub max_jerk: Option<f64>,
}

/// A serial chain: joints then the tool (flange) transform.
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    pub joints: Vec<Joint>,
    pub tool: Isometry3<f64>,
}

/// IK tolerances and effort.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    pub pos_tol_m: f64,
    pub rot_tol_rad: f64,
    pub max_iters: usize,
    /// Seeds tried after the reference and home configurations.
    pub extra_seeds: usize,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions {
            // 0.01 mm and 0.006 deg: ten times inside what the hand needs.
            pos_tol_m: 1e-5,
            rot_tol_rad: 1e-4,
            max_iters: 150,
            extra_seeds: 40,
        }
    }
}

/// A solved configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    pub q: Vec<f64>,
    pub pos_err_m: f64,
    pub rot_err_rad: f64,
    /// Which seed converged (0: the reference).
    pub seed: usize,
    pub iterations: usize,
}

/// Why a pose has no joint solution.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IkError {
    #[error("unreachable: the target is {distance_m:.3} m from the shoulder; this arm reaches at most {reach_m:.3} m")]
    OutOfReach { distance_m: f64, reach_m: f64 },
    #[error("unreachable: no solution within joint limits from {seeds} seeds; the closest misses by {pos_mm:.2} mm and {rot_deg:.2} deg{}", limits_note(.at_limit))]
    NoSolution {
        seeds: usize,
        pos_mm: f64,
        rot_deg: f64,
        /// Joints pinned at a limit in the closest attempt.
        at_limit: Vec<String>,
    },
    #[error("expected {expected} joint values, got {got}")]
    WrongLength { expected: usize, got: usize },
}

fn limits_note(at: &[String]) -> String {
    if at.is_empty() {
        String::new()
    } else {
        format!(" with {} at a limit", at.join(", "))
    }
}

/// A small deterministic generator for IK seeds (the same seeds every run).
pub(crate) struct SeedGen(pub(crate) u64);

impl SeedGen {
    /// The next number in [0, 1).
    pub(crate) fn next(&mut self) -> f64 {
        // SplitMix64.
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

impl Chain {
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    fn check_len(&self, q: &[f64]) -> Result<(), IkError> {
        if q.len() != self.dof() {
            return Err(IkError::WrongLength {
                expected: self.dof(),
                got: q.len(),
            });
        }
        Ok(())
    }

    /// Flange pose in the base frame.
    pub fn fk(&self, q: &[f64]) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        for (j, &qi) in self.joints.iter().zip(q) {
            t = t * j.fixed * UnitQuaternion::from_axis_angle(&j.axis, qi);
        }
        t * self.tool
    }

    /// The chain's polyline in the base frame: the base origin, each joint's origin and the
    /// flange (`dof + 2` points; the links between them carry the collision capsules).
    pub fn points(&self, q: &[f64]) -> Vec<nalgebra::Point3<f64>> {
        let mut t = Isometry3::identity();
        let mut out = Vec::with_capacity(self.dof() + 2);
        out.push(nalgebra::Point3::origin());
        for (j, &qi) in self.joints.iter().zip(q) {
            t *= j.fixed;
            out.push(nalgebra::Point3::from(t.translation.vector));
            t *= UnitQuaternion::from_axis_angle(&j.axis, qi);
        }
        out.push(nalgebra::Point3::from((t * self.tool).translation.vector));
        out
    }

    /// Flange pose and the 6 x n geometric Jacobian (linear rows first) in the base frame.
    pub fn fk_jacobian(&self, q: &[f64]) -> (Isometry3<f64>, SMatrix<f64, 6, 7>) {
        let mut t = Isometry3::identity();
        let mut axes = [(Vector3::zeros(), Vector3::zeros()); 7];
        for (i, (j, &qi)) in self.joints.iter().zip(q).enumerate() {
            t *= j.fixed;
            axes[i] = (t.translation.vector, t.rotation * j.axis.into_inner());
            t *= UnitQuaternion::from_axis_angle(&j.axis, qi);
        }
        let end = t * self.tool;
        let pe = end.translation.vector;
        let mut jac = SMatrix::<f64, 6, 7>::zeros();
        for (i, (p, z)) in axes.iter().enumerate().take(self.dof()) {
            let v = z.cross(&(pe - p));
            jac.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
            jac.fixed_view_mut::<3, 1>(3, i).copy_from(z);
        }
        (end, jac)
    }

    /// Whether every joint is inside its limits.
    pub fn within_limits(&self, q: &[f64]) -> bool {
        self.joints
            .iter()
            .zip(q)
            .all(|(j, &v)| v >= j.min - 1e-9 && v <= j.max + 1e-9)
    }

    /// The shoulder: where the second joint's axis sits at q = 0 (the centre of the reach sphere).
    pub fn shoulder(&self) -> Vector3<f64> {
        let mut t = Isometry3::identity();
        for j in self.joints.iter().take(2) {
            t *= j.fixed;
        }
        t.translation.vector
    }

    /// An upper bound of the distance from the shoulder to the flange.
    pub fn reach(&self) -> f64 {
        self.joints
            .iter()
            .skip(2)
            .map(|j| j.fixed.translation.vector.norm())
            .sum::<f64>()
            + self.tool.translation.vector.norm()
    }

    /// One damped least-squares descent from `seed`. Returns (q, pos err, rot err, iterations).
    fn descend(
        &self,
        target: &Isometry3<f64>,
        seed: &[f64],
        o: &IkOptions,
    ) -> (Vec<f64>, f64, f64, usize) {
        let n = self.dof();
        let mut q = seed.to_vec();
        let (mut cur, mut jac) = self.fk_jacobian(&q);
        let mut e = twist_error(&cur, target);
        let mut cost = e.norm_squared();
        let mut lambda = 1e-2;
        for it in 0..o.max_iters {
            let (pe, re) = pose_error(&cur, target);
            if pe <= o.pos_tol_m && re <= o.rot_tol_rad {
                return (q, pe, re, it);
            }
            let j = jac.columns(0, n);
            let jjt: Matrix6<f64> = j * j.transpose();
            let a = jjt + Matrix6::identity() * (lambda * lambda);
            let Some(y) = a.cholesky().map(|c| c.solve(&e)) else {
                lambda *= 10.0;
                continue;
            };
            let mut dq = j.transpose() * y;
            let norm = dq.norm();
            if norm > 0.4 {
                dq *= 0.4 / norm;
            }
            let trial: Vec<f64> = (0..n)
                .map(|i| (q[i] + dq[i]).clamp(self.joints[i].min, self.joints[i].max))
                .collect();
            let (tc, tj) = self.fk_jacobian(&trial);
            let te: Vector6<f64> = twist_error(&tc, target);
            let tcost = te.norm_squared();
            if tcost < cost {
                q = trial;
                cur = tc;
                jac = tj;
                e = te;
                cost = tcost;
                lambda = (lambda * 0.3).max(1e-5);
            } else {
                lambda = (lambda * 4.0).min(1.0);
                if lambda >= 1.0 && norm < 1e-9 {
                    break;
                }
            }
        }
        let (pe, re) = pose_error(&cur, target);
        (q, pe, re, o.max_iters)
    }

    /// Solves for a configuration that puts the flange at `target` (base frame), starting from
    /// `reference` (the current configuration), then `home`, then fixed pseudo-random seeds.
    pub fn ik(
        &self,
        target: &Isometry3<f64>,
        reference: &[f64],
        home: &[f64],
        o: &IkOptions,
    ) -> Result<IkSolution, IkError> {
        self.check_len(reference)?;
        self.check_len(home)?;
        let d = (target.translation.vector - self.shoulder()).norm();
        let reach = self.reach();
        if d > reach {
            return Err(IkError::OutOfReach {
                distance_m: d,
                reach_m: reach,
            });
        }
        let clamp = |q: &[f64]| -> Vec<f64> {
            q.iter()
                .zip(&self.joints)
                .map(|(&v, j)| v.clamp(j.min, j.max))
                .collect()
        };
        let mut gen = SeedGen(0x5eed);
        let mut best: Option<(Vec<f64>, f64, f64)> = None;
        let total = 2 + o.extra_seeds;
        for s in 0..total {
            let seed = match s {
                0 => clamp(reference),
                1 => clamp(home),
                _ => self
                    .joints
                    .iter()
                    .map(|j| j.min + (j.max - j.min) * gen.next())
                    .collect(),
            };
            let (q, pe, re, it) = self.descend(target, &seed, o);
            if pe <= o.pos_tol_m && re <= o.rot_tol_rad {
                return Ok(IkSolution {
                    q,
                    pos_err_m: pe,
                    rot_err_rad: re,
                    seed: s,
                    iterations: it,
                });
            }
            let score = pe + 0.1 * re;
            if best.as_ref().is_none_or(|b| score < b.1 + 0.1 * b.2) {
                best = Some((q, pe, re));
            }
        }
        let (q, pe, re) = best.expect("at least one seed");
        let at_limit = self
            .joints
            .iter()
            .zip(&q)
            .filter(|(j, &v)| (v - j.min).abs() < 1e-6 || (v - j.max).abs() < 1e-6)
            .map(|(j, _)| j.name.clone())
            .collect();
        Err(IkError::NoSolution {
            seeds: total,
            pos_mm: pe * 1000.0,
            rot_deg: re.to_degrees(),
            at_limit,
        })
    }
}

/// A joint-space move with a quintic time scaling (zero velocity and acceleration at both ends).
#[derive(Debug, Clone, PartialEq)]
pub struct JointTrajectory {
    pub from: Vec<f64>,
    pub to: Vec<f64>,
    pub duration_s: f64,
}

/// Peaks of the quintic's normalised velocity (15/8), acceleration (10/√3) and jerk (60).
const QUINTIC_PEAK: f64 = 1.875;
const QUINTIC_ACC: f64 = 5.773_502_691_896_258;
const QUINTIC_JERK: f64 = 60.0;
/// A move is planned to these fractions of a joint's acceleration and jerk limits: headroom for
/// the waypoint motion an arm follows (`trajectory::of_plan`), which approximates the quintic.
/// Its first and last segments start and end at rest with a central-difference velocity at
/// their other end, which makes their jerk twice the quintic's peak (120 d/T³ against 60 d/T³)
/// whatever the sampling: hence less than half for the jerk.
pub const PLAN_HEADROOM_ACC: f64 = 0.8;
pub const PLAN_HEADROOM_JERK: f64 = 0.45;

impl JointTrajectory {
    /// The shortest quintic move whose every joint stays within `scale` x its velocity limit
    /// and within [`PLAN_HEADROOM_ACC`] and [`PLAN_HEADROOM_JERK`] of its acceleration and jerk
    /// limits (where it has them:
    /// short moves are bound by these, long ones by the velocity).
    pub fn plan(chain: &Chain, from: &[f64], to: &[f64], scale: f64) -> JointTrajectory {
        let scale = scale.clamp(1e-3, 1.0);
        let duration_s = chain
            .joints
            .iter()
            .zip(from.iter().zip(to))
            .map(|(j, (a, b))| {
                let d = (b - a).abs();
                let by_v = QUINTIC_PEAK * d / (j.max_velocity * scale);
                let by_a = j
                    .max_acceleration
                    .map_or(0.0, |a| (QUINTIC_ACC * d / (a * PLAN_HEADROOM_ACC)).sqrt());
                let by_j = j.max_jerk.map_or(0.0, |x| {
                    (QUINTIC_JERK * d / (x * PLAN_HEADROOM_JERK)).cbrt()
                });
                by_v.max(by_a).max(by_j)
            })
            .fold(0.0, f64::max);
        JointTrajectory {
            from: from.to_vec(),
            to: to.to_vec(),
            duration_s,
        }
    }

    /// Configuration and velocities at `t` seconds from the start.
    pub fn sample(&self, t: f64) -> (Vec<f64>, Vec<f64>) {
        if self.duration_s <= 0.0 {
            return (self.to.clone(), vec![0.0; self.to.len()]);
        }
        let u = (t / self.duration_s).clamp(0.0, 1.0);
        let s = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
        let ds = 30.0 * u * u * (1.0 - u) * (1.0 - u) / self.duration_s;
        let q = self
            .from
            .iter()
            .zip(&self.to)
            .map(|(a, b)| a + (b - a) * s)
            .collect();
        let v = self
            .from
            .iter()
            .zip(&self.to)
            .map(|(a, b)| (b - a) * ds)
            .collect();
        (q, v)
    }
}
