//! Primitives and ray intersection.
//!
//! Rays are `o + t·d` with `d` not necessarily unit length (camera rays have camera-space
//! z = −1, so t is depth); every routine works for any non-zero `d`.

use glam::Vec3;

/// A primitive's shape, in world coordinates (z up).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    Sphere {
        centre: Vec3,
        radius: f32,
    },
    /// Axis-aligned box.
    Box {
        min: Vec3,
        max: Vec3,
    },
    /// Vertical (z-axis) capped cylinder: `base` is the centre of its bottom cap.
    Cylinder {
        base: Vec3,
        radius: f32,
        height: f32,
    },
}

/// A shape with the index of its material in [`super::SynthScene::materials`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Primitive {
    pub shape: Shape,
    pub material: usize,
}

/// The nearest intersection of a ray with the scene.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter (camera depth for camera rays).
    pub t: f32,
    pub point: Vec3,
    /// Outward unit normal of the surface.
    pub normal: Vec3,
    /// Index into the scene's primitives.
    pub primitive: usize,
}

impl Shape {
    /// The smallest t > `t_min` where the ray meets the surface, with the outward normal.
    pub fn intersect(&self, o: Vec3, d: Vec3, t_min: f32) -> Option<(f32, Vec3)> {
        let ray = Ray { o, d, t_min };
        match *self {
            Shape::Sphere { centre, radius } => ray.hit_sphere(centre, radius),
            Shape::Box { min, max } => ray.hit_box(min, max),
            Shape::Cylinder {
                base,
                radius,
                height,
            } => ray.hit_cylinder(base, radius, height),
        }
    }

    /// Axis-aligned bounding box (min, max).
    pub fn aabb(&self) -> (Vec3, Vec3) {
        match *self {
            Shape::Sphere { centre, radius } => {
                (centre - Vec3::splat(radius), centre + Vec3::splat(radius))
            }
            Shape::Box { min, max } => (min, max),
            Shape::Cylinder {
                base,
                radius,
                height,
            } => (
                base - Vec3::new(radius, radius, 0.0),
                base + Vec3::new(radius, radius, height),
            ),
        }
    }

    /// The largest distance from `p` to a point of the shape.
    pub fn farthest_from(&self, p: Vec3) -> f32 {
        match *self {
            Shape::Sphere { centre, radius } => (centre - p).length() + radius,
            Shape::Box { min, max } => {
                let far = (min - p).abs().max((max - p).abs());
                far.length()
            }
            Shape::Cylinder {
                base,
                radius,
                height,
            } => {
                let dxy = ((base.x - p.x).powi(2) + (base.y - p.y).powi(2)).sqrt() + radius;
                let dz = (base.z - p.z).abs().max((base.z + height - p.z).abs());
                (dxy * dxy + dz * dz).sqrt()
            }
        }
    }
}

/// A ray `o + t·d` and the parameter its hits must exceed: the query of
/// [`Shape::intersect`], one method per shape.
struct Ray {
    o: Vec3,
    d: Vec3,
    t_min: f32,
}

impl Ray {
    fn hit_sphere(&self, centre: Vec3, radius: f32) -> Option<(f32, Vec3)> {
        let Ray { o, d, t_min } = *self;
        let oc = o - centre;
        let a = d.length_squared();
        let b = oc.dot(d);
        // b² − a(|oc|² − r²) = a r² − |oc × d|²: the second form has no
        // cancellation when the ray passes far from the centre relative to r.
        let disc = a * radius * radius - oc.cross(d).length_squared();
        if disc < 0.0 {
            return None;
        }
        let s = disc.sqrt();
        let t = [(-b - s) / a, (-b + s) / a]
            .into_iter()
            .find(|&t| t > t_min)?;
        Some((t, (o + t * d - centre) / radius))
    }

    /// The slab method: the ray is inside the box between the last entry and the first
    /// exit over the three axes.
    fn hit_box(&self, min: Vec3, max: Vec3) -> Option<(f32, Vec3)> {
        let Ray { o, d, t_min } = *self;
        let mut t_near = f32::NEG_INFINITY;
        let mut t_far = f32::INFINITY;
        let (mut near_axis, mut far_axis) = (0usize, 0usize);
        for k in 0..3 {
            if d[k] == 0.0 {
                if o[k] < min[k] || o[k] > max[k] {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / d[k];
            let (t0, t1) = {
                let a = (min[k] - o[k]) * inv;
                let b = (max[k] - o[k]) * inv;
                if a < b {
                    (a, b)
                } else {
                    (b, a)
                }
            };
            if t0 > t_near {
                t_near = t0;
                near_axis = k;
            }
            if t1 < t_far {
                t_far = t1;
                far_axis = k;
            }
        }
        if t_near > t_far {
            return None;
        }
        // Entering through the face whose normal opposes d on near_axis; from
        // inside, leaving through the face along d on far_axis.
        let axis_normal = |k: usize, sign: f32| {
            let mut n = Vec3::ZERO;
            n[k] = sign;
            n
        };
        if t_near > t_min {
            Some((t_near, axis_normal(near_axis, -d[near_axis].signum())))
        } else if t_far > t_min {
            Some((t_far, axis_normal(far_axis, d[far_axis].signum())))
        } else {
            None
        }
    }

    fn hit_cylinder(&self, base: Vec3, radius: f32, height: f32) -> Option<(f32, Vec3)> {
        let Ray { o, d, t_min } = *self;
        let top = base.z + height;
        let mut best: Option<(f32, Vec3)> = None;
        let mut consider = |t: f32, n: Vec3| {
            if t > t_min && best.is_none_or(|(bt, _)| t < bt) {
                best = Some((t, n));
            }
        };
        // Side: |(o + t d − base)_xy| = r, with z within the caps.
        let (ox, oy) = (o.x - base.x, o.y - base.y);
        let a = d.x * d.x + d.y * d.y;
        if a > 0.0 {
            let b = ox * d.x + oy * d.y;
            let cross = ox * d.y - oy * d.x;
            let disc = a * radius * radius - cross * cross;
            // Missing the infinite cylinder misses the caps too (they lie inside it).
            if disc < 0.0 {
                return None;
            }
            let s = disc.sqrt();
            for t in [(-b - s) / a, (-b + s) / a] {
                let z = o.z + t * d.z;
                if z >= base.z && z <= top {
                    let p = o + t * d;
                    consider(t, Vec3::new(p.x - base.x, p.y - base.y, 0.0) / radius);
                }
            }
        }
        // Caps.
        if d.z != 0.0 {
            for (z, nz) in [(base.z, -1.0), (top, 1.0)] {
                let t = (z - o.z) / d.z;
                let (x, y) = (ox + t * d.x, oy + t * d.y);
                if x * x + y * y <= radius * radius {
                    consider(t, Vec3::new(0.0, 0.0, nz));
                }
            }
        }
        best
    }
}

/// Whether a ray misses a sphere entirely (a cheap early out before the primitives).
pub fn misses_sphere(o: Vec3, d: Vec3, centre: Vec3, radius: f32) -> bool {
    let oc = o - centre;
    let a = d.length_squared();
    let b = oc.dot(d);
    let inside = oc.length_squared() <= radius * radius;
    // Outside and pointing away, or passing farther than the radius from the centre.
    !inside && (b > 0.0 || oc.cross(d).length_squared() > a * radius * radius)
}

/// The nearest hit of the ray over `prims` with t > `t_min`.
pub fn trace(prims: &[Primitive], o: Vec3, d: Vec3, t_min: f32) -> Option<Hit> {
    trace_among(prims, 0..prims.len(), o, d, t_min)
}

/// [`trace`] over the primitives at `candidates` (ascending indices, so that ties between
/// equal t resolve as over the full list).
pub fn trace_among(
    prims: &[Primitive],
    candidates: impl IntoIterator<Item = usize>,
    o: Vec3,
    d: Vec3,
    t_min: f32,
) -> Option<Hit> {
    let mut best: Option<(f32, Vec3, usize)> = None;
    for i in candidates {
        if let Some((t, n)) = prims[i].shape.intersect(o, d, t_min) {
            if best.is_none_or(|(bt, _, _)| t < bt) {
                best = Some((t, n, i));
            }
        }
    }
    best.map(|(t, normal, primitive)| Hit {
        t,
        point: o + t * d,
        normal,
        primitive,
    })
}

/// Whether anything lies along the ray at t > `t_min` (shadow rays: any hit will do).
pub fn occluded(prims: &[Primitive], o: Vec3, d: Vec3, t_min: f32) -> bool {
    prims
        .iter()
        .any(|p| p.shape.intersect(o, d, t_min).is_some())
}
