//! A road centreline: a planar polyline built from straights and arcs, with arc-length queries.

use rand::Rng;

/// One piece of the centreline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Piece {
    Straight {
        length: f64,
    },
    /// Signed turn angle (radians, positive = left) on a circle of `radius`.
    Arc {
        radius: f64,
        angle: f64,
    },
}

/// A polyline sampled about every metre, with cumulative arc length.
#[derive(Debug, Clone)]
pub struct Centerline {
    pub points: Vec<[f64; 2]>,
    pub s: Vec<f64>,
}

/// Nearest point on the centreline to a query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    pub distance: f64,
    /// Arc length of the nearest point.
    pub s: f64,
    /// +1 when the query lies left of the direction of travel, -1 right.
    pub side: f64,
}

impl Centerline {
    /// Samples the pieces from `start` heading `heading` (radians) every `step` metres.
    pub fn from_pieces(pieces: &[Piece], start: [f64; 2], heading: f64, step: f64) -> Self {
        let mut points = vec![start];
        let (mut x, mut y, mut h) = (start[0], start[1], heading);
        for piece in pieces {
            match *piece {
                Piece::Straight { length } => {
                    let n = (length / step).ceil().max(1.0) as usize;
                    let ds = length / n as f64;
                    for _ in 0..n {
                        x += ds * h.cos();
                        y += ds * h.sin();
                        points.push([x, y]);
                    }
                }
                Piece::Arc { radius, angle } => {
                    let length = radius * angle.abs();
                    let n = (length / step).ceil().max(1.0) as usize;
                    let dh = angle / n as f64;
                    for _ in 0..n {
                        // Chord of the sub-arc, taken at the mid heading.
                        let chord = 2.0 * radius * (dh.abs() / 2.0).sin();
                        let mid = h + dh / 2.0;
                        x += chord * mid.cos();
                        y += chord * mid.sin();
                        h += dh;
                        points.push([x, y]);
                    }
                }
            }
        }
        let mut s = Vec::with_capacity(points.len());
        let mut acc = 0.0;
        for (i, p) in points.iter().enumerate() {
            if i > 0 {
                let q = points[i - 1];
                acc += ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
            }
            s.push(acc);
        }
        Self { points, s }
    }

    /// A seeded street: straights of 30-140 m joined by junction turns (about 90 degrees)
    /// and gentle bends, covering at least `length` metres.
    pub fn random(rng: &mut impl Rng, length: f64) -> Vec<Piece> {
        let mut pieces = Vec::new();
        let mut total = 0.0;
        while total < length {
            let l = rng.random_range(30.0..140.0);
            pieces.push(Piece::Straight { length: l });
            total += l;
            let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let (radius, angle) = if rng.random_bool(0.45) {
                (
                    rng.random_range(16.0..26.0),
                    sign * rng.random_range(1.3..1.75),
                )
            } else {
                (
                    rng.random_range(60.0..200.0),
                    sign * rng.random_range(0.1..0.45),
                )
            };
            pieces.push(Piece::Arc { radius, angle });
            total += radius * angle.abs();
        }
        pieces
    }

    pub fn length(&self) -> f64 {
        *self.s.last().unwrap_or(&0.0)
    }

    /// Position and unit tangent at arc length `s` (clamped to the ends).
    pub fn at(&self, s: f64) -> ([f64; 2], [f64; 2]) {
        let n = self.points.len();
        if n < 2 {
            return (self.points.first().copied().unwrap_or([0.0; 2]), [1.0, 0.0]);
        }
        let s = s.clamp(0.0, self.length());
        let i = match self.s.binary_search_by(|v| v.total_cmp(&s)) {
            Ok(i) => i.min(n - 2),
            Err(i) => (i.max(1) - 1).min(n - 2),
        };
        let (a, b) = (self.points[i], self.points[i + 1]);
        let seg = self.s[i + 1] - self.s[i];
        let f = if seg > 0.0 {
            (s - self.s[i]) / seg
        } else {
            0.0
        };
        let d = [
            (b[0] - a[0]) / seg.max(1e-12),
            (b[1] - a[1]) / seg.max(1e-12),
        ];
        ([a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])], d)
    }

    /// The unit tangent at vertex `i`, averaged over its two segments (for gap-free ribbons).
    pub fn vertex_tangent(&self, i: usize) -> [f64; 2] {
        let n = self.points.len();
        let a = self.points[i.saturating_sub(1)];
        let b = self.points[(i + 1).min(n - 1)];
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let l = (dx * dx + dy * dy).sqrt().max(1e-12);
        [dx / l, dy / l]
    }

    /// Nearest point on the polyline (brute force over segments: a few hundred).
    pub fn project(&self, q: [f64; 2]) -> Projection {
        let mut best = Projection {
            distance: f64::INFINITY,
            s: 0.0,
            side: 1.0,
        };
        for i in 0..self.points.len().saturating_sub(1) {
            let (a, b) = (self.points[i], self.points[i + 1]);
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let l2 = dx * dx + dy * dy;
            if l2 <= 0.0 {
                continue;
            }
            let f = (((q[0] - a[0]) * dx + (q[1] - a[1]) * dy) / l2).clamp(0.0, 1.0);
            let (px, py) = (a[0] + f * dx, a[1] + f * dy);
            let d = ((q[0] - px).powi(2) + (q[1] - py).powi(2)).sqrt();
            if d < best.distance {
                let cross = dx * (q[1] - a[1]) - dy * (q[0] - a[0]);
                best = Projection {
                    distance: d,
                    s: self.s[i] + f * l2.sqrt(),
                    side: if cross >= 0.0 { 1.0 } else { -1.0 },
                };
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quarter_circle_ends_where_expected() {
        let c = Centerline::from_pieces(
            &[
                Piece::Straight { length: 10.0 },
                Piece::Arc {
                    radius: 20.0,
                    angle: std::f64::consts::FRAC_PI_2,
                },
            ],
            [0.0, 0.0],
            0.0,
            1.0,
        );
        let end = *c.points.last().unwrap();
        assert!((end[0] - 30.0).abs() < 1e-9 && (end[1] - 20.0).abs() < 1e-9);
        // Chords are slightly shorter than the arc: 10 + 10 pi minus a hair.
        assert!((c.length() - (10.0 + 10.0 * std::f64::consts::PI)).abs() < 0.01);
        let p = c.project([5.0, 3.0]);
        assert!((p.distance - 3.0).abs() < 1e-9 && (p.s - 5.0).abs() < 1e-9 && p.side > 0.0);
        assert!(c.project([5.0, -2.0]).side < 0.0);
        let (pos, tan) = c.at(4.5);
        assert!((pos[0] - 4.5).abs() < 1e-9 && (tan[0] - 1.0).abs() < 1e-9);
    }
}
