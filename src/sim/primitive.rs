//! Geometric primitives and their exact ray intersections.

use nalgebra::{Matrix3, Vector3};

/// A 3-vector in world metres (f32: 0.1 mm resolution within a few km of the origin).
pub type V3 = Vector3<f32>;

/// A ray with a unit direction; `inv_dir` speeds up box tests.
#[derive(Debug, Clone, Copy)]
pub struct Ray {
    pub origin: V3,
    pub dir: V3,
    pub inv_dir: V3,
}

impl Ray {
    /// `dir` is normalised here.
    pub fn new(origin: V3, dir: V3) -> Self {
        let dir = dir.normalize();
        Self {
            origin,
            dir,
            inv_dir: V3::new(1.0 / dir.x, 1.0 / dir.y, 1.0 / dir.z),
        }
    }

    pub fn at(&self, t: f32) -> V3 {
        self.origin + self.dir * t
    }
}

/// Where a ray crosses a primitive: entry and exit distance, the outward normal at entry,
/// and whether the entry face is the primitive's "front" face (a box's local -y face).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Span {
    pub t_in: f32,
    pub t_out: f32,
    pub normal: V3,
    pub front: bool,
}

/// An axis-aligned bounding box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: V3,
    pub max: V3,
}

impl Aabb {
    pub fn empty() -> Self {
        Self {
            min: V3::repeat(f32::INFINITY),
            max: V3::repeat(f32::NEG_INFINITY),
        }
    }

    pub fn around(center: V3, half: V3) -> Self {
        Self {
            min: center - half,
            max: center + half,
        }
    }

    pub fn grow(&mut self, other: &Aabb) {
        self.min = self.min.inf(&other.min);
        self.max = self.max.sup(&other.max);
    }

    pub fn grow_point(&mut self, p: &V3) {
        self.min = self.min.inf(p);
        self.max = self.max.sup(p);
    }

    pub fn centroid(&self) -> V3 {
        (self.min + self.max) * 0.5
    }

    /// Half the surface area (the SAH cost only needs proportions).
    pub fn half_area(&self) -> f32 {
        let d = self.max - self.min;
        if d.x < 0.0 {
            return 0.0;
        }
        d.x * d.y + d.y * d.z + d.z * d.x
    }

    /// Slab test: the entry distance if the ray meets the box before `t_max`.
    #[inline]
    pub fn hit(&self, ray: &Ray, t_max: f32) -> Option<f32> {
        let t1 = (self.min - ray.origin).component_mul(&ray.inv_dir);
        let t2 = (self.max - ray.origin).component_mul(&ray.inv_dir);
        let lo = t1.inf(&t2);
        let hi = t1.sup(&t2);
        let t_enter = lo.x.max(lo.y).max(lo.z).max(0.0);
        let t_exit = hi.x.min(hi.y).min(hi.z).min(t_max);
        (t_enter <= t_exit).then_some(t_enter)
    }
}

/// The shapes the simulator builds scenes from.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// Triangle a, b, c (one-sided normal (b-a)x(c-a), but hit from both sides).
    Triangle { a: V3, e1: V3, e2: V3 },
    /// A bounded plane: centre, unit in-plane axes u and v with half-sizes.
    Quad {
        center: V3,
        u: V3,
        v: V3,
        half_u: f32,
        half_v: f32,
    },
    /// An oriented box: `axes` rows are the local x, y, z unit axes in world coordinates.
    Box {
        center: V3,
        axes: Matrix3<f32>,
        half: V3,
    },
    /// A finite capped cylinder along a unit axis.
    Cylinder {
        center: V3,
        axis: V3,
        radius: f32,
        half_len: f32,
    },
    /// An oriented ellipsoid with semi-axes along the rows of `axes` (a sphere when equal).
    Ellipsoid {
        center: V3,
        axes: Matrix3<f32>,
        semi: V3,
    },
}

impl Shape {
    pub fn triangle(a: V3, b: V3, c: V3) -> Self {
        Shape::Triangle {
            a,
            e1: b - a,
            e2: c - a,
        }
    }

    /// A box turned by `yaw` about +z.
    pub fn yaw_box(center: V3, yaw: f32, half: V3) -> Self {
        Shape::Box {
            center,
            axes: yaw_axes(yaw),
            half,
        }
    }

    pub fn sphere(center: V3, radius: f32) -> Self {
        Shape::Ellipsoid {
            center,
            axes: Matrix3::identity(),
            semi: V3::repeat(radius),
        }
    }

    /// An ellipsoid turned by `yaw` about +z.
    pub fn yaw_ellipsoid(center: V3, yaw: f32, semi: V3) -> Self {
        Shape::Ellipsoid {
            center,
            axes: yaw_axes(yaw),
            semi,
        }
    }

    /// A vertical cylinder standing on `base`.
    pub fn upright_cylinder(base: V3, radius: f32, height: f32) -> Self {
        Shape::Cylinder {
            center: base + V3::new(0.0, 0.0, height * 0.5),
            axis: V3::z(),
            radius,
            half_len: height * 0.5,
        }
    }

    pub fn aabb(&self) -> Aabb {
        match self {
            Shape::Triangle { a, e1, e2 } => {
                let mut b = Aabb::empty();
                b.grow_point(a);
                b.grow_point(&(a + e1));
                b.grow_point(&(a + e2));
                b
            }
            Shape::Quad {
                center,
                u,
                v,
                half_u,
                half_v,
            } => Aabb::around(*center, u.abs() * *half_u + v.abs() * *half_v),
            Shape::Box { center, axes, half } => {
                Aabb::around(*center, axes.transpose().abs() * half)
            }
            Shape::Cylinder {
                center,
                axis,
                radius,
                half_len,
            } => {
                let ext = axis.map(|a| (1.0 - a * a).max(0.0).sqrt() * radius + a.abs() * half_len);
                Aabb::around(*center, ext)
            }
            Shape::Ellipsoid { center, axes, semi } => {
                // Extent along world axis i: sqrt(sum_j (axes[j][i] semi_j)^2).
                let m = axes.transpose();
                let ext = V3::from_fn(|i, _| {
                    (0..3)
                        .map(|j| (m[(i, j)] * semi[j]).powi(2))
                        .sum::<f32>()
                        .sqrt()
                });
                Aabb::around(*center, ext)
            }
        }
    }

    /// The ray's span through the shape, if it enters at t_in > 0 (a ray starting inside misses).
    pub fn intersect(&self, ray: &Ray) -> Option<Span> {
        const EPS: f32 = 1e-5;
        match self {
            Shape::Triangle { a, e1, e2 } => {
                // Möller–Trumbore.
                let p = ray.dir.cross(e2);
                let det = e1.dot(&p);
                if det.abs() < 1e-12 {
                    return None;
                }
                let inv = 1.0 / det;
                let s = ray.origin - a;
                let u = s.dot(&p) * inv;
                if !(0.0..=1.0).contains(&u) {
                    return None;
                }
                let q = s.cross(e1);
                let v = ray.dir.dot(&q) * inv;
                if v < 0.0 || u + v > 1.0 {
                    return None;
                }
                let t = e2.dot(&q) * inv;
                (t > EPS).then(|| {
                    let n = e1.cross(e2).normalize();
                    Span {
                        t_in: t,
                        t_out: t,
                        normal: if n.dot(&ray.dir) > 0.0 { -n } else { n },
                        front: false,
                    }
                })
            }
            Shape::Quad {
                center,
                u,
                v,
                half_u,
                half_v,
            } => {
                let n = u.cross(v);
                let denom = n.dot(&ray.dir);
                if denom.abs() < 1e-12 {
                    return None;
                }
                let t = n.dot(&(center - ray.origin)) / denom;
                if t <= EPS {
                    return None;
                }
                let d = ray.at(t) - center;
                (d.dot(u).abs() <= *half_u && d.dot(v).abs() <= *half_v).then(|| Span {
                    t_in: t,
                    t_out: t,
                    normal: if denom > 0.0 { -n } else { n },
                    front: false,
                })
            }
            Shape::Box { center, axes, half } => {
                let o = axes * (ray.origin - center);
                let d = axes * ray.dir;
                let mut t_in = f32::NEG_INFINITY;
                let mut t_out = f32::INFINITY;
                let mut axis_in = 0usize;
                for i in 0..3 {
                    if d[i].abs() < 1e-12 {
                        if o[i].abs() > half[i] {
                            return None;
                        }
                        continue;
                    }
                    let inv = 1.0 / d[i];
                    let (mut t0, mut t1) = ((-half[i] - o[i]) * inv, (half[i] - o[i]) * inv);
                    if t0 > t1 {
                        std::mem::swap(&mut t0, &mut t1);
                    }
                    if t0 > t_in {
                        t_in = t0;
                        axis_in = i;
                    }
                    t_out = t_out.min(t1);
                }
                if t_in > t_out || t_in <= EPS {
                    return None;
                }
                // Entry face normal: against the ray's local direction on the entry axis.
                let sign = if d[axis_in] > 0.0 { -1.0 } else { 1.0 };
                let normal = axes.row(axis_in).transpose() * sign;
                Some(Span {
                    t_in,
                    t_out,
                    normal,
                    front: axis_in == 1 && sign < 0.0,
                })
            }
            Shape::Cylinder {
                center,
                axis,
                radius,
                half_len,
            } => {
                let oc = ray.origin - center;
                let d_ax = ray.dir.dot(axis);
                let o_ax = oc.dot(axis);
                let dp = ray.dir - axis * d_ax;
                let op = oc - axis * o_ax;
                let a = dp.norm_squared();
                let b = 2.0 * dp.dot(&op);
                let c = op.norm_squared() - radius * radius;
                // Side interval (all t if parallel and inside the radius).
                let (mut s0, mut s1) = if a < 1e-12 {
                    if c > 0.0 {
                        return None;
                    }
                    (f32::NEG_INFINITY, f32::INFINITY)
                } else {
                    let disc = b * b - 4.0 * a * c;
                    if disc < 0.0 {
                        return None;
                    }
                    let sq = disc.sqrt();
                    ((-b - sq) / (2.0 * a), (-b + sq) / (2.0 * a))
                };
                let mut side_entry = true;
                // Cap slab interval.
                if d_ax.abs() < 1e-12 {
                    if o_ax.abs() > *half_len {
                        return None;
                    }
                } else {
                    let (mut c0, mut c1) = ((-half_len - o_ax) / d_ax, (half_len - o_ax) / d_ax);
                    if c0 > c1 {
                        std::mem::swap(&mut c0, &mut c1);
                    }
                    if c0 > s0 {
                        s0 = c0;
                        side_entry = false;
                    }
                    s1 = s1.min(c1);
                }
                if s0 > s1 || s0 <= EPS {
                    return None;
                }
                let normal = if side_entry {
                    (op + dp * s0).normalize()
                } else if d_ax > 0.0 {
                    -axis
                } else {
                    *axis
                };
                Some(Span {
                    t_in: s0,
                    t_out: s1,
                    normal,
                    front: false,
                })
            }
            Shape::Ellipsoid { center, axes, semi } => {
                // Map into the unit sphere's space: x' = (A (x - c)) / semi.
                let o = (axes * (ray.origin - center)).component_div(semi);
                let d = (axes * ray.dir).component_div(semi);
                let a = d.norm_squared();
                let b = o.dot(&d);
                let c = o.norm_squared() - 1.0;
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                let sq = disc.sqrt();
                let (t0, t1) = ((-b - sq) / a, (-b + sq) / a);
                if t0 <= EPS {
                    return None;
                }
                let p = o + d * t0;
                // Normal of the unit sphere mapped back: A^T (p / semi).
                let normal = (axes.transpose() * p.component_div(semi)).normalize();
                Some(Span {
                    t_in: t0,
                    t_out: t1,
                    normal,
                    front: false,
                })
            }
        }
    }
}

/// Rows: the local x, y, z axes of a frame turned by `yaw` about +z.
pub fn yaw_axes(yaw: f32) -> Matrix3<f32> {
    let (s, c) = yaw.sin_cos();
    Matrix3::new(c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() < 1e-4
    }

    #[test]
    fn triangle_hit_and_miss() {
        let tri = Shape::triangle(
            V3::new(5.0, -1.0, -1.0),
            V3::new(5.0, 1.0, -1.0),
            V3::new(5.0, 0.0, 1.0),
        );
        let s = tri.intersect(&Ray::new(V3::zeros(), V3::x())).unwrap();
        assert!(close(s.t_in, 5.0));
        assert!(close(s.normal.x, -1.0));
        // Oblique ray to (5, 0.5, 0): length sqrt(25.25).
        let s = tri
            .intersect(&Ray::new(V3::zeros(), V3::new(5.0, 0.5, 0.0)))
            .unwrap();
        assert!(close(s.t_in, 25.25f32.sqrt()));
        assert!(
            tri.intersect(&Ray::new(V3::zeros(), V3::new(5.0, 0.0, 1.5)))
                .is_none()
        );
        assert!(tri.intersect(&Ray::new(V3::zeros(), -V3::x())).is_none());
    }

    #[test]
    fn quad_bounds() {
        let q = Shape::Quad {
            center: V3::new(0.0, 0.0, -2.0),
            u: V3::x(),
            v: V3::y(),
            half_u: 1.0,
            half_v: 0.5,
        };
        // 45 degrees down towards +x hits z = -2 at x = 2: outside half_u = 1.
        assert!(
            q.intersect(&Ray::new(V3::zeros(), V3::new(1.0, 0.0, -1.0)))
                .is_none()
        );
        let s = q
            .intersect(&Ray::new(V3::zeros(), V3::new(1.0, 0.0, -2.0)))
            .unwrap();
        assert!(close(s.t_in, 5f32.sqrt()));
        assert!(close(s.normal.z, 1.0));
    }

    #[test]
    fn rotated_box_entry_exit_and_front_face() {
        // A 2 x 4 x 2 box at (10, 0, 0) turned 90 degrees: its local y (front normal -y) points to -x.
        let b = Shape::yaw_box(
            V3::new(10.0, 0.0, 0.0),
            std::f32::consts::FRAC_PI_2,
            V3::new(1.0, 2.0, 1.0),
        );
        let s = b.intersect(&Ray::new(V3::zeros(), V3::x())).unwrap();
        // Local y half-size 2 lies along world x after the turn.
        assert!(close(s.t_in, 8.0) && close(s.t_out, 12.0));
        assert!(close(s.normal.x, -1.0));
        assert!(!s.front);
        let s = b
            .intersect(&Ray::new(V3::new(20.0, 0.0, 0.0), -V3::x()))
            .unwrap();
        assert!(close(s.t_in, 8.0) && s.front);
        // Inside the box: no hit.
        assert!(
            b.intersect(&Ray::new(V3::new(10.0, 0.0, 0.0), V3::x()))
                .is_none()
        );
    }

    #[test]
    fn cylinder_side_and_cap() {
        let c = Shape::upright_cylinder(V3::new(5.0, 0.0, 0.0), 0.5, 2.0);
        let s = c
            .intersect(&Ray::new(V3::new(0.0, 0.0, 1.0), V3::x()))
            .unwrap();
        assert!(close(s.t_in, 4.5) && close(s.t_out, 5.5));
        assert!(close(s.normal.x, -1.0));
        // From above straight down onto the top cap at z = 2.
        let s = c
            .intersect(&Ray::new(V3::new(5.2, 0.1, 10.0), -V3::z()))
            .unwrap();
        assert!(close(s.t_in, 8.0) && close(s.normal.z, 1.0));
        // Passing above the top.
        assert!(
            c.intersect(&Ray::new(V3::new(0.0, 0.0, 2.5), V3::x()))
                .is_none()
        );
        // Offset ray at y = 0.3: chord half-length sqrt(0.25 - 0.09) = 0.4.
        let s = c
            .intersect(&Ray::new(V3::new(0.0, 0.3, 1.0), V3::x()))
            .unwrap();
        assert!(close(s.t_in, 4.6) && close(s.t_out, 5.4));
    }

    #[test]
    fn sphere_and_ellipsoid() {
        let s = Shape::sphere(V3::new(0.0, 10.0, 0.0), 2.0);
        let h = s.intersect(&Ray::new(V3::zeros(), V3::y())).unwrap();
        assert!(close(h.t_in, 8.0) && close(h.t_out, 12.0) && close(h.normal.y, -1.0));
        // Ellipsoid with semi-axes (3, 1, 1) turned 90 degrees: the long axis lies along world y.
        let e = Shape::yaw_ellipsoid(
            V3::new(0.0, 10.0, 0.0),
            std::f32::consts::FRAC_PI_2,
            V3::new(3.0, 1.0, 1.0),
        );
        let h = e.intersect(&Ray::new(V3::zeros(), V3::y())).unwrap();
        assert!(close(h.t_in, 7.0) && close(h.t_out, 13.0));
        let h = e
            .intersect(&Ray::new(V3::new(-5.0, 10.0, 0.0), V3::x()))
            .unwrap();
        assert!(close(h.t_in, 4.0) && close(h.normal.x, -1.0));
        let b = e.aabb();
        assert!(close(b.max.y, 13.0) && close(b.max.x, 1.0));
    }

    #[test]
    fn aabb_slab() {
        let b = Aabb::around(V3::new(5.0, 0.0, 0.0), V3::repeat(1.0));
        let r = Ray::new(V3::zeros(), V3::x());
        assert!(close(b.hit(&r, 100.0).unwrap(), 4.0));
        assert!(b.hit(&r, 3.0).is_none());
        assert!(b.hit(&Ray::new(V3::zeros(), V3::y()), 100.0).is_none());
    }
}
