//! Collision checking of arm motions: capsules per link from the embodiment file, the bench top
//! and fixed bodies (a humanoid's torso), objects carried in the hands, and a conservative
//! sweep along timed joint trajectories.
//!
//! A motion is checked at time steps short enough that no point of any arm moves more than the
//! stated resolution between two of them, and each arm's capsules are inflated by half of what
//! it can move in one step: a collision anywhere along the continuous motion is found (no false
//! negatives; a near miss within the resolution may be reported). Pure arithmetic.

use nalgebra::Point3;

use crate::embodiment::Arm;
use crate::kinematics::JointTrajectory;
pub use crate::shape::{capsule_distance, point, segment_distance, ArmGeometry, Capsule};

/// What a body is, for the report.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub enum Body {
    /// Link `i` of an arm (0: from its base to the first joint).
    Link {
        arm: String,
        link: usize,
    },
    Hand {
        arm: String,
    },
    /// An object carried in an arm's hand.
    Held {
        arm: String,
        object: String,
    },
    /// A fixed body of the embodiment (a torso).
    Fixed(String),
    Bench,
}

impl std::fmt::Display for Body {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Body::Link { arm, link } => write!(f, "arm `{arm}` link {link}"),
            Body::Hand { arm } => write!(f, "arm `{arm}`'s hand"),
            Body::Held { arm, object } => write!(f, "`{object}` in arm `{arm}`'s hand"),
            Body::Fixed(n) => write!(f, "`{n}`"),
            Body::Bench => write!(f, "the bench top"),
        }
    }
}

/// An arm's bodies at configuration `q`: its links, its hand and what the hand carries (capsules
/// in the hand frame).
pub fn arm_bodies(
    arm: &Arm,
    geo: &ArmGeometry,
    q: &[f64],
    held: Option<(&str, &[Capsule])>,
) -> Vec<(Body, Capsule)> {
    let pts = arm.chain.points(q);
    let mut out = Vec::with_capacity(pts.len() + 4);
    for (i, w) in pts.windows(2).enumerate() {
        out.push((
            Body::Link {
                arm: arm.name.clone(),
                link: i,
            },
            Capsule {
                a: arm.base * w[0],
                b: arm.base * w[1],
                radius: geo.link_radii_m.get(i).copied().unwrap_or(0.0),
            },
        ));
    }
    let hand = arm.hand_pose(q);
    out.push((
        Body::Hand {
            arm: arm.name.clone(),
        },
        geo.hand.transformed(&hand),
    ));
    if let Some((object, caps)) = held {
        for c in caps {
            out.push((
                Body::Held {
                    arm: arm.name.clone(),
                    object: object.to_string(),
                },
                c.transformed(&hand),
            ));
        }
    }
    out
}

/// The fixed world the arms move in.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// The bench top's height in the workstation frame.
    pub bench_top_z_m: f64,
    pub fixed: Vec<(String, Capsule)>,
}

/// Resting contact is not a collision: a body may reach this far into the bench top (an object
/// set down in its holder, a pad at the holder's seat).
pub const BENCH_TOUCH_M: f64 = 0.002;

/// Two bodies that touch.
#[derive(Debug, Clone, PartialEq)]
pub struct Contact {
    pub a: Body,
    pub b: Body,
    /// Surface distance (negative: overlap), without the sweep's inflation.
    pub distance_m: f64,
}

/// An arm's first link is its mount, rigid on the bench or the torso (both humanoid arms start
/// at the same torso point): it is not checked.
fn checked(b: &Body) -> bool {
    !matches!(b, Body::Link { link: 0, .. })
}

/// Contacts among bodies of different arms, and of each arm with the bench and the fixed
/// bodies; `inflate[k]` grows arm `k`'s capsules (the sweep's allowance).
pub fn contacts(scene: &Scene, arms: &[Vec<(Body, Capsule)>], inflate: &[f64]) -> Vec<Contact> {
    let mut out = vec![];
    for (k, bodies) in arms.iter().enumerate() {
        let grow = inflate.get(k).copied().unwrap_or(0.0);
        for (b, c) in bodies {
            if !checked(b) {
                continue;
            }
            let low = c.a.z.min(c.b.z) - c.radius - grow;
            if low < scene.bench_top_z_m - BENCH_TOUCH_M {
                out.push(Contact {
                    a: b.clone(),
                    b: Body::Bench,
                    distance_m: c.a.z.min(c.b.z) - c.radius - scene.bench_top_z_m,
                });
            }
            for (n, f) in &scene.fixed {
                let d = capsule_distance(c, f);
                if d - grow < 0.0 {
                    out.push(Contact {
                        a: b.clone(),
                        b: Body::Fixed(n.clone()),
                        distance_m: d,
                    });
                }
            }
        }
        for (k2, others) in arms.iter().enumerate().skip(k + 1) {
            let grow2 = inflate.get(k2).copied().unwrap_or(0.0);
            for (b, c) in bodies.iter().filter(|(b, _)| checked(b)) {
                for (o, d) in others.iter().filter(|(o, _)| checked(o)) {
                    let dist = capsule_distance(c, d);
                    if dist - grow - grow2 < 0.0 {
                        out.push(Contact {
                            a: b.clone(),
                            b: o.clone(),
                            distance_m: dist,
                        });
                    }
                }
            }
        }
    }
    out
}

/// One timed joint move of an arm, and what its hand carries meanwhile.
#[derive(Debug, Clone, PartialEq)]
pub struct Move {
    pub start_s: f64,
    pub trajectory: JointTrajectory,
    /// Who planned it (a protocol node), for the report.
    pub by: String,
    pub held: Option<(String, Vec<Capsule>)>,
}

/// An arm's motions over a run: where it starts and its moves in time order (it holds still
/// between them, carrying what the last move carried).
#[derive(Debug, Clone)]
pub struct Timeline<'a> {
    pub arm: &'a Arm,
    pub geometry: &'a ArmGeometry,
    pub start: Vec<f64>,
    pub moves: Vec<Move>,
}

impl Timeline<'_> {
    /// Configuration at `t`, the move under way (or the last one before), and the move's peak
    /// joint-speed sum (rad/s: the sweep's allowance per second).
    fn at(&self, t: f64) -> (Vec<f64>, Option<&Move>, f64) {
        let mut q = self.start.clone();
        let mut last = None;
        for m in &self.moves {
            if t < m.start_s {
                break;
            }
            let end = m.start_s + m.trajectory.duration_s;
            if t <= end {
                let (qt, _) = m.trajectory.sample(t - m.start_s);
                return (qt, Some(m), peak_speed(&m.trajectory));
            }
            q = m.trajectory.to.clone();
            last = Some(m);
        }
        (q, last, 0.0)
    }

    /// Longest lever from any joint to any point this arm (with its hand and load) can move.
    fn lever_m(&self) -> f64 {
        let load = self
            .moves
            .iter()
            .flat_map(|m| m.held.iter().flat_map(|(_, c)| c.iter()))
            .map(|c| c.a.coords.norm().max(c.b.coords.norm()) + c.radius)
            .fold(0.0, f64::max);
        let hand = self
            .geometry
            .hand
            .a
            .coords
            .norm()
            .max(self.geometry.hand.b.coords.norm())
            + self.geometry.hand.radius;
        self.arm.chain.reach() + self.arm.mount.translation.vector.norm() + hand + load
    }
}

/// The sum over joints of the move's peak speed (the quintic's peak is 15/8 of the mean).
fn peak_speed(tr: &JointTrajectory) -> f64 {
    if tr.duration_s <= 0.0 {
        return 0.0;
    }
    tr.from
        .iter()
        .zip(&tr.to)
        .map(|(a, b)| (b - a).abs())
        .sum::<f64>()
        * 1.875
        / tr.duration_s
}

/// The first collision along the timelines, checked so that no point of an arm moves more than
/// `resolution_m` between two checks.
#[derive(Debug, Clone, PartialEq)]
pub struct Collision {
    pub t_s: f64,
    pub contact: Contact,
    /// The moves under way (or last made) by each arm involved.
    pub during: Vec<String>,
}

/// The sweep's span (s) and its number of steps: short enough that no point of any arm moves
/// more than `resolution_m` in one (the fastest move's peak joint speeds times the arm's lever).
pub fn sweep_steps(timelines: &[Timeline<'_>], resolution_m: f64) -> (f64, usize) {
    let resolution_m = resolution_m.max(1e-4);
    let end = timelines
        .iter()
        .flat_map(|tl| tl.moves.iter().map(|m| m.start_s + m.trajectory.duration_s))
        .fold(0.0, f64::max);
    let fastest = timelines
        .iter()
        .map(|tl| {
            let v = tl
                .moves
                .iter()
                .map(|m| peak_speed(&m.trajectory))
                .fold(0.0, f64::max);
            v * tl.lever_m()
        })
        .fold(0.0, f64::max);
    let steps = if fastest > 0.0 {
        (end * fastest / resolution_m).ceil().min(1e8) as usize
    } else {
        0
    };
    (end, steps)
}

/// Checks every arm's timeline against the others, the bench and the fixed bodies; returns the
/// deepest point of the first collision, if any.
pub fn check(scene: &Scene, timelines: &[Timeline<'_>], resolution_m: f64) -> Option<Collision> {
    let (end, steps) = sweep_steps(timelines, resolution_m);
    let at = |k: usize| -> Option<Collision> {
        let t = if steps == 0 {
            0.0
        } else {
            end * k as f64 / steps as f64
        };
        let step = if steps == 0 { 0.0 } else { end / steps as f64 };
        let mut bodies = Vec::with_capacity(timelines.len());
        let mut inflate = Vec::with_capacity(timelines.len());
        let mut during = vec![];
        for tl in timelines {
            let (q, m, speed) = tl.at(t);
            let held = m.and_then(|m| m.held.as_ref());
            bodies.push(arm_bodies(
                tl.arm,
                tl.geometry,
                &q,
                held.map(|(o, c)| (o.as_str(), c.as_slice())),
            ));
            inflate.push(speed * tl.lever_m() * step / 2.0);
            during.push(m.map_or(String::new(), |m| m.by.clone()));
        }
        let c = contacts(scene, &bodies, &inflate)
            .into_iter()
            .min_by(|a, b| a.distance_m.total_cmp(&b.distance_m))?;
        let arm_of = |b: &Body| match b {
            Body::Link { arm, .. } | Body::Hand { arm } | Body::Held { arm, .. } => {
                Some(arm.clone())
            }
            _ => None,
        };
        let by: Vec<String> = [arm_of(&c.a), arm_of(&c.b)]
            .into_iter()
            .flatten()
            .filter_map(|a| {
                timelines
                    .iter()
                    .position(|tl| tl.arm.name == a)
                    .map(|i| during[i].clone())
            })
            .filter(|s| !s.is_empty())
            .collect();
        Some(Collision {
            t_s: t,
            contact: c,
            during: by,
        })
    };
    // The first contact, then the deepest point of that episode (what the report gives).
    let first = (0..=steps).find_map(|k| at(k).map(|c| (k, c)))?;
    let (k0, mut worst) = first;
    for k in k0 + 1..=steps {
        match at(k) {
            Some(c) if c.contact.a == worst.contact.a && c.contact.b == worst.contact.b => {
                if c.contact.distance_m < worst.contact.distance_m {
                    worst = c;
                }
            }
            _ => break,
        }
    }
    Some(worst)
}

/// An object's parts (cylinders in the hand frame, mm) as capsules (m).
pub fn object_capsules(obj: &tasks::object::ObjectSpec) -> Vec<Capsule> {
    obj.parts
        .iter()
        .map(|p| {
            let r = p.diameter_mm / 2000.0;
            let (z0, z1) = (p.z_mm[0] / 1000.0, p.z_mm[1] / 1000.0);
            // The capsule's caps stay inside the part's ends where the part is long enough.
            let (a, b) = if z1 - z0 > 2.0 * r {
                (z0 + r, z1 - r)
            } else {
                let m = (z0 + z1) / 2.0;
                (m, m)
            };
            let x = p.x_mm / 1000.0;
            Capsule {
                a: Point3::new(x, 0.0, a),
                b: Point3::new(x, 0.0, b),
                radius: r,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(x: f64, y: f64, z: f64) -> Point3<f64> {
        Point3::new(x, y, z)
    }

    #[test]
    fn segment_distance_cases() {
        // Crossing at right angles, 1 apart in z.
        let d = segment_distance(
            &p(-1., 0., 0.),
            &p(1., 0., 0.),
            &p(0., -1., 1.),
            &p(0., 1., 1.),
        );
        assert!((d - 1.0).abs() < 1e-12);
        // Parallel, offset.
        let d = segment_distance(
            &p(0., 0., 0.),
            &p(1., 0., 0.),
            &p(0., 2., 0.),
            &p(1., 2., 0.),
        );
        assert!((d - 2.0).abs() < 1e-12);
        // End to end along a line.
        let d = segment_distance(
            &p(0., 0., 0.),
            &p(1., 0., 0.),
            &p(3., 0., 0.),
            &p(4., 0., 0.),
        );
        assert!((d - 2.0).abs() < 1e-12);
        // Points.
        let d = segment_distance(
            &p(0., 0., 0.),
            &p(0., 0., 0.),
            &p(0., 3., 4.),
            &p(0., 3., 4.),
        );
        assert!((d - 5.0).abs() < 1e-12);
        // Point to segment.
        let d = segment_distance(
            &p(0.5, 1., 0.),
            &p(0.5, 1., 0.),
            &p(0., 0., 0.),
            &p(1., 0., 0.),
        );
        assert!((d - 1.0).abs() < 1e-12);
    }

    #[test]
    fn segment_distance_matches_dense_sampling() {
        let mut s = 7u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        for _ in 0..200 {
            let v: Vec<Point3<f64>> = (0..4).map(|_| p(rnd(), rnd(), rnd())).collect();
            let d = segment_distance(&v[0], &v[1], &v[2], &v[3]);
            let mut best = f64::INFINITY;
            let n = 200;
            for i in 0..=n {
                let a = v[0] + (v[1] - v[0]) * (i as f64 / n as f64);
                for j in 0..=n {
                    let b = v[2] + (v[3] - v[2]) * (j as f64 / n as f64);
                    best = best.min((a - b).norm());
                }
            }
            assert!(d <= best + 1e-9, "{d} > sampled {best}");
            assert!(best - d < 0.02, "{d} vs sampled {best}");
        }
    }
}
