//! Shapes the collision models are made of: [`Capsule`]s, the distance between two of them, and
//! an arm's [`ArmGeometry`] (a radius per link and the hand's capsule) as embodiment files give
//! it. [`crate::collision`] places them on arms and checks motions; pure arithmetic.

use nalgebra::{Isometry3, Point3, Vector3};

/// A capsule: the points within `radius` of the segment `a`-`b`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Capsule {
    pub a: Point3<f64>,
    pub b: Point3<f64>,
    pub radius: f64,
}

impl Capsule {
    pub fn transformed(&self, t: &Isometry3<f64>) -> Capsule {
        Capsule {
            a: t * self.a,
            b: t * self.b,
            radius: self.radius,
        }
    }
}

/// Closest distance between segments p0-p1 and q0-q1 (Ericson, Real-Time Collision Detection
/// 5.1.9, with the degenerate cases).
pub fn segment_distance(
    p0: &Point3<f64>,
    p1: &Point3<f64>,
    q0: &Point3<f64>,
    q1: &Point3<f64>,
) -> f64 {
    let d1 = p1 - p0;
    let d2 = q1 - q0;
    let r = p0 - q0;
    let a = d1.dot(&d1);
    let e = d2.dot(&d2);
    let f = d2.dot(&r);
    const EPS: f64 = 1e-12;
    let (s, t) = if a <= EPS && e <= EPS {
        (0.0, 0.0)
    } else if a <= EPS {
        (0.0, (f / e).clamp(0.0, 1.0))
    } else {
        let c = d1.dot(&r);
        if e <= EPS {
            ((-c / a).clamp(0.0, 1.0), 0.0)
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s = if denom > EPS {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t = (b * s + f) / e;
            if t < 0.0 {
                t = 0.0;
                s = (-c / a).clamp(0.0, 1.0);
            } else if t > 1.0 {
                t = 1.0;
                s = ((b - c) / a).clamp(0.0, 1.0);
            }
            (s, t)
        }
    };
    let c1 = p0 + d1 * s;
    let c2 = q0 + d2 * t;
    (c1 - c2).norm()
}

/// Surface distance between two capsules (negative: they overlap).
pub fn capsule_distance(x: &Capsule, y: &Capsule) -> f64 {
    segment_distance(&x.a, &x.b, &y.a, &y.b) - x.radius - y.radius
}

/// An arm's collision model: one capsule radius per link (base to the first joint, joint to
/// joint, the last joint to the flange) and the hand's capsule in the hand frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmGeometry {
    pub link_radii_m: Vec<f64>,
    pub hand: Capsule,
}

/// A vector helper for tests and files.
pub fn point(v: [f64; 3]) -> Point3<f64> {
    Point3::from(Vector3::new(v[0], v[1], v[2]))
}
