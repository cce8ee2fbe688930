//! Scene generation: a seeded street along a centreline, with road, curbs, sidewalks, terrain,
//! buildings, houses, parked cars, trees, poles, signs, people, fences, walls and fields.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use super::material::{Material, SurfaceClass};
use super::primitive::{Shape, V3};
use super::props::{self, Facade, Place, SceneBuilder, VehicleKind};
use super::road::Centerline;
use super::scene::Scene;
use super::terrain::Terrain;

/// What lines one side of the street over a stretch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum District {
    /// Rows of multi-storey buildings close to the sidewalk.
    Urban,
    /// Detached houses behind fences, hedges and front yards.
    Residential,
    /// Fields with scattered trees and bushes, distant buildings.
    Open,
}

/// Cross-section of the street.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CrossSection {
    /// Half the carriageway width, metres.
    pub half_width: f64,
    /// Height of the crown above the road edges.
    pub camber: f64,
    /// Curb height above the road edge.
    pub curb: f64,
    /// Sidewalk (or verge) width left and right.
    pub sidewalk: [f64; 2],
    /// The ego lane's offset from the centreline (negative: right of travel).
    pub lane_offset: f64,
}

impl CrossSection {
    /// Road surface height above the terrain at lateral offset `v`.
    pub fn road_lift(&self, v: f64) -> f64 {
        let f = (v / self.half_width).clamp(-1.0, 1.0);
        self.camber * (1.0 - f * f)
    }

    fn sidewalk_width(&self, side: f64) -> f64 {
        if side > 0.0 {
            self.sidewalk[0]
        } else {
            self.sidewalk[1]
        }
    }
}

/// A generated world: the scene and what the trajectory needs to drive it.
#[derive(Debug, Clone)]
pub struct World {
    pub scene: Scene,
    pub road: Centerline,
    pub terrain: Terrain,
    pub section: CrossSection,
    /// Arc length where the drive starts (the road runs on before and after).
    pub start_s: f64,
}

/// Extra road before the first and after the last frame, so every scan sees a full street.
pub const LEAD: f64 = 110.0;

/// Fine terrain cells near the road (small enough to meet the sidewalk without gaps).
const FINE: f64 = 0.8;
/// Fine cells per coarse cell along each axis.
const SUB: usize = 6;
/// How far from the road terrain is built.
const TERRAIN_REACH: f64 = 110.0;

impl World {
    /// Generates a street for a drive of `drive_length` metres from `seed`.
    pub fn generate(seed: u64, drive_length: f64) -> Self {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let mut pieces = vec![super::road::Piece::Straight { length: LEAD }];
        pieces.extend(Centerline::random(&mut rng, drive_length + 10.0));
        pieces.push(super::road::Piece::Straight { length: LEAD });
        let heading = rng.random_range(0.0..std::f64::consts::TAU);
        let road = Centerline::from_pieces(&pieces, [0.0, 0.0], heading, 1.0);
        let max_slope = rng.random_range(0.005..0.04);
        let terrain = Terrain::random(&mut rng, max_slope);
        let half_width = rng.random_range(3.4..6.8);
        let section = CrossSection {
            half_width,
            camber: 0.02 * half_width,
            curb: rng.random_range(0.1..0.17),
            sidewalk: [rng.random_range(2.1..4.5), rng.random_range(2.1..4.5)],
            lane_offset: -(half_width * 0.5).min(2.0),
        };
        let mut generator = Generator {
            b: SceneBuilder::default(),
            road: &road,
            terrain: &terrain,
            section,
            districts: [Vec::new(), Vec::new()],
        };
        generator.plan_districts(&mut rng);
        generator.road_surface(&mut rng);
        generator.terrain_grid(&mut rng);
        for side in [1.0, -1.0] {
            generator.line_side(side, &mut rng);
            generator.parked_cars(side, &mut rng);
        }
        let scene = generator.b.build();
        Self {
            scene,
            road,
            terrain,
            section,
            start_s: LEAD,
        }
    }
}

struct Generator<'a> {
    b: SceneBuilder,
    road: &'a Centerline,
    terrain: &'a Terrain,
    section: CrossSection,
    /// Per side (left, right): (start s, end s, district), in order.
    districts: [Vec<(f64, f64, District)>; 2],
}

fn side_index(side: f64) -> usize {
    if side > 0.0 { 0 } else { 1 }
}

impl Generator<'_> {
    fn plan_districts(&mut self, rng: &mut impl Rng) {
        fn pick(rng: &mut impl Rng) -> District {
            let u: f64 = rng.random();
            if u < 0.45 {
                District::Urban
            } else if u < 0.85 {
                District::Residential
            } else {
                District::Open
            }
        }
        let total = self.road.length();
        let mut s = 0.0;
        while s < total {
            let len = rng.random_range(60.0..220.0);
            let main = pick(rng);
            for d in &mut self.districts {
                let k = if rng.random_bool(0.75) {
                    main
                } else {
                    pick(rng)
                };
                d.push((s, s + len, k));
            }
            s += len;
        }
    }

    fn district(&self, side: f64, s: f64) -> District {
        let list = &self.districts[side_index(side)];
        list.iter()
            .find(|(a, b, _)| s >= *a && s < *b)
            .or(list.last())
            .map_or(District::Urban, |d| d.2)
    }

    /// World point at arc length `s`, lateral offset `v` (left positive), height `z`.
    fn at(&self, s: f64, v: f64) -> ([f64; 2], f64) {
        let (p, t) = self.road.at(s);
        let q = [p[0] - t[1] * v, p[1] + t[0] * v];
        (q, t[1].atan2(t[0]))
    }

    /// Ground (terrain + curb level) height at a world point off the road.
    fn ground(&self, q: [f64; 2]) -> f64 {
        self.terrain.height(q[0], q[1]) + self.section.curb
    }

    fn v3(q: [f64; 2], z: f64) -> V3 {
        V3::new(q[0] as f32, q[1] as f32, z as f32)
    }

    /// A place on the ground at (s, v), local y pointing away from the road on `side`.
    fn place_off_road(&self, s: f64, v: f64, side: f64) -> Place {
        let (q, yaw) = self.at(s, v);
        Place::new(
            Self::v3(q, self.ground(q)),
            props::facing_away(yaw as f32, side as f32),
        )
    }

    /// True when all given world points keep at least `min_dist` from the centreline.
    fn clear_of_road(&self, pts: &[[f64; 2]], min_dist: f64) -> bool {
        pts.iter()
            .all(|q| self.road.project(*q).distance >= min_dist)
    }

    /// Road ribbon with camber, curb faces, sidewalks and centre-line dashes.
    fn road_surface(&mut self, rng: &mut impl Rng) {
        let sec = self.section;
        let asphalt = self.b.material(Material::solid(
            rng.random_range(0.26..0.36),
            SurfaceClass::Road,
        ));
        let paving = self.b.material(Material::solid(
            rng.random_range(0.28..0.42),
            SurfaceClass::Sidewalk,
        ));
        let verge = self.b.material(Material::solid(
            rng.random_range(0.3..0.45),
            SurfaceClass::Terrain,
        ));
        let curb = self
            .b
            .material(Material::solid(0.38, SurfaceClass::Sidewalk));
        let paint = self.b.material(Material::solid(0.75, SurfaceClass::Road));
        let w = sec.half_width;
        let across = [-w, -w / 2.0, 0.0, w / 2.0, w];
        let n = self.road.points.len();
        let point = |i: usize, v: f64, lift: f64| -> V3 {
            let p = self.road.points[i];
            let t = self.road.vertex_tangent(i);
            let q = [p[0] - t[1] * v, p[1] + t[0] * v];
            Self::v3(q, self.terrain.height(q[0], q[1]) + lift)
        };
        let mut tris: Vec<(V3, V3, V3, u32)> = Vec::new();
        for i in 0..n - 1 {
            let s_mid = 0.5 * (self.road.s[i] + self.road.s[i + 1]);
            for k in 0..across.len() - 1 {
                let (v0, v1) = (across[k], across[k + 1]);
                let a = point(i, v0, sec.road_lift(v0));
                let b = point(i + 1, v0, sec.road_lift(v0));
                let c = point(i + 1, v1, sec.road_lift(v1));
                let d = point(i, v1, sec.road_lift(v1));
                tris.push((a, b, c, asphalt));
                tris.push((a, c, d, asphalt));
            }
            for side in [1.0, -1.0] {
                let ws = sec.sidewalk_width(side);
                let top = match self.district(side, s_mid) {
                    District::Open => verge,
                    _ => paving,
                };
                let (v0, v1) = (side * w, side * (w + ws));
                // Curb face from the road edge up to the sidewalk.
                let (a, b) = (point(i, v0, 0.0), point(i + 1, v0, 0.0));
                let (c, d) = (point(i + 1, v0, sec.curb), point(i, v0, sec.curb));
                tris.push((a, b, c, curb));
                tris.push((a, c, d, curb));
                let (e, f) = (point(i + 1, v1, sec.curb), point(i, v1, sec.curb));
                tris.push((d, c, e, top));
                tris.push((d, e, f, top));
            }
        }
        for (a, b, c, m) in tris {
            self.b.add(Shape::triangle(a, b, c), m);
        }
        // Dashed centre line on two-lane roads: 3 m dashes every 9 m.
        if w >= 4.2 {
            let mut s = rng.random_range(0.0..9.0);
            while s + 3.0 < self.road.length() {
                let (p0, _) = self.at(s, 0.0);
                let (p1, _) = self.at(s + 3.0, 0.0);
                let z0 = self.terrain.height(p0[0], p0[1]) + sec.camber + 0.01;
                let z1 = self.terrain.height(p1[0], p1[1]) + sec.camber + 0.01;
                let a = Self::v3(p0, z0);
                let b = Self::v3(p1, z1);
                let u = (b - a).normalize();
                let side = V3::new(-u.y, u.x, 0.0).normalize();
                self.b.add(
                    Shape::Quad {
                        center: (a + b) * 0.5,
                        u,
                        v: side,
                        half_u: (b - a).norm() * 0.5,
                        half_v: 0.06,
                    },
                    paint,
                );
                s += 9.0;
            }
        }
    }

    /// Terrain at curb level: coarse cells far from the road, fine cells near it.
    fn terrain_grid(&mut self, rng: &mut impl Rng) {
        let sec = self.section;
        let w = sec.half_width;
        let ws_max = sec.sidewalk[0].max(sec.sidewalk[1]);
        let mats = [
            self.b.material(Material::solid(
                rng.random_range(0.25..0.4),
                SurfaceClass::Terrain,
            )),
            self.b.material(Material::solid(
                rng.random_range(0.3..0.5),
                SurfaceClass::Terrain,
            )),
            self.b.material(Material::solid(
                rng.random_range(0.28..0.48),
                SurfaceClass::Terrain,
            )),
        ];
        let coarse = FINE * SUB as f64;
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in &self.road.points {
            for d in 0..2 {
                lo[d] = lo[d].min(p[d] - TERRAIN_REACH);
                hi[d] = hi[d].max(p[d] + TERRAIN_REACH);
            }
        }
        let nx = ((hi[0] - lo[0]) / coarse).ceil() as usize;
        let ny = ((hi[1] - lo[1]) / coarse).ceil() as usize;
        // Distance of every coarse grid vertex (and centres) to the road.
        let dist = |x: f64, y: f64| self.road.project([x, y]);
        let mut corner = vec![0.0f64; (nx + 1) * (ny + 1)];
        for j in 0..=ny {
            for i in 0..=nx {
                corner[j * (nx + 1) + i] =
                    dist(lo[0] + i as f64 * coarse, lo[1] + j as f64 * coarse).distance;
            }
        }
        let mut tris: Vec<(V3, V3, V3, u32)> = Vec::new();
        let vertex = |x: f64, y: f64| Self::v3([x, y], self.ground([x, y]));
        for j in 0..ny {
            for i in 0..nx {
                let (x0, y0) = (lo[0] + i as f64 * coarse, lo[1] + j as f64 * coarse);
                let c = [
                    corner[j * (nx + 1) + i],
                    corner[j * (nx + 1) + i + 1],
                    corner[(j + 1) * (nx + 1) + i],
                    corner[(j + 1) * (nx + 1) + i + 1],
                ];
                let cmin = c.iter().cloned().fold(f64::INFINITY, f64::min);
                if cmin > TERRAIN_REACH {
                    continue;
                }
                let centre = dist(x0 + coarse / 2.0, y0 + coarse / 2.0);
                let mat = mats[self.terrain_kind(centre.side, centre.s)];
                let far = w + ws_max + 0.5;
                let mids = [
                    (x0 + coarse / 2.0, y0),
                    (x0, y0 + coarse / 2.0),
                    (x0 + coarse, y0 + coarse / 2.0),
                    (x0 + coarse / 2.0, y0 + coarse),
                ];
                if cmin > far
                    && centre.distance > far
                    && mids.iter().all(|&(x, y)| dist(x, y).distance > far)
                {
                    let (a, b) = (vertex(x0, y0), vertex(x0 + coarse, y0));
                    let (cc, d) = (vertex(x0 + coarse, y0 + coarse), vertex(x0, y0 + coarse));
                    tris.push((a, b, cc, mat));
                    tris.push((a, cc, d, mat));
                    continue;
                }
                // Fine cells; keep those whose corners all lie 0.6 m beyond the road edge.
                let mut fd = [[0.0f64; SUB + 1]; SUB + 1];
                for (fj, row) in fd.iter_mut().enumerate() {
                    for (fi, d) in row.iter_mut().enumerate() {
                        *d = dist(x0 + fi as f64 * FINE, y0 + fj as f64 * FINE).distance;
                    }
                }
                for fj in 0..SUB {
                    for fi in 0..SUB {
                        let ok = [
                            fd[fj][fi],
                            fd[fj][fi + 1],
                            fd[fj + 1][fi],
                            fd[fj + 1][fi + 1],
                        ]
                        .iter()
                        .all(|&d| d > w + 0.6);
                        if !ok {
                            continue;
                        }
                        let (x, y) = (x0 + fi as f64 * FINE, y0 + fj as f64 * FINE);
                        let (a, b) = (vertex(x, y), vertex(x + FINE, y));
                        let (cc, d) = (vertex(x + FINE, y + FINE), vertex(x, y + FINE));
                        tris.push((a, b, cc, mat));
                        tris.push((a, cc, d, mat));
                    }
                }
            }
        }
        for (a, b, c, m) in tris {
            self.b.add(Shape::triangle(a, b, c), m);
        }
    }

    fn terrain_kind(&self, side: f64, s: f64) -> usize {
        match self.district(side, s) {
            District::Urban => 0,
            District::Residential => 1,
            District::Open => 2,
        }
    }

    /// Everything beyond the curb on one side, district by district.
    fn line_side(&mut self, side: f64, rng: &mut impl Rng) {
        let districts = self.districts[side_index(side)].clone();
        for (a, b, kind) in districts {
            match kind {
                District::Urban => self.urban(side, a, b, rng),
                District::Residential => self.residential(side, a, b, rng),
                District::Open => self.open(side, a, b, rng),
            }
            self.sidewalk_furniture(side, a, b, kind, rng);
        }
    }

    /// Outer edge of the sidewalk on `side`.
    fn frontage(&self, side: f64) -> f64 {
        self.section.half_width + self.section.sidewalk_width(side)
    }

    /// Places a building whose street face starts `setback` beyond the sidewalk, if it fits.
    #[allow(clippy::too_many_arguments)]
    fn try_building(
        &mut self,
        side: f64,
        s: f64,
        setback: f64,
        width: f64,
        depth: f64,
        height: f64,
        house: bool,
        rng: &mut impl Rng,
    ) -> bool {
        let v0 = self.frontage(side) + setback;
        let place = self.place_off_road(s, side * v0, side);
        let corners: Vec<[f64; 2]> = [
            (-width / 2.0, 0.0),
            (width / 2.0, 0.0),
            (-width / 2.0, depth),
            (width / 2.0, depth),
            (0.0, 0.0),
        ]
        .iter()
        .map(|&(x, y)| {
            let p = place.p(x as f32, y as f32, 0.0);
            [p.x as f64, p.y as f64]
        })
        .collect();
        if !self.clear_of_road(&corners, self.frontage(side) - 0.05) {
            return false;
        }
        if house {
            props::house(&mut self.b, place, width as f32, depth as f32, rng);
        } else {
            let facade = Facade::random(rng, width as f32);
            props::building(
                &mut self.b,
                place,
                width as f32,
                depth as f32,
                height as f32,
                &facade,
                rng,
            );
        }
        true
    }

    fn urban(&mut self, side: f64, start: f64, end: f64, rng: &mut impl Rng) {
        let mut s = start;
        let setback = if rng.random_bool(0.6) {
            0.0
        } else {
            rng.random_range(0.5..4.0)
        };
        while s < end {
            if rng.random_bool(0.12) {
                s += rng.random_range(3.0..9.0);
                continue;
            }
            let width = rng.random_range(8.0..24.0);
            let depth = rng.random_range(10.0..20.0);
            let height = rng.random_range(7.0..22.0);
            self.try_building(
                side,
                s + width / 2.0,
                setback,
                width,
                depth,
                height,
                false,
                rng,
            );
            // A taller block behind, filling gaps seen by the upper lasers.
            if rng.random_bool(0.3) {
                let back = setback + depth + rng.random_range(5.0..25.0);
                let h2 = rng.random_range(10.0..28.0);
                self.try_building(side, s + width / 2.0, back, width, 12.0, h2, false, rng);
            }
            s += width
                + if rng.random_bool(0.7) {
                    0.0
                } else {
                    rng.random_range(0.5..2.0)
                };
        }
    }

    fn residential(&mut self, side: f64, start: f64, end: f64, rng: &mut impl Rng) {
        let mut s = start;
        let boundary = rng.random_range(0..4);
        while s < end {
            let lot = rng.random_range(12.0..26.0);
            let sc = s + lot / 2.0;
            let width = rng.random_range(7.5..13.0f64).min(lot - 3.0);
            let setback = rng.random_range(3.0..10.0);
            let depth = rng.random_range(8.0..12.0);
            self.try_building(side, sc, setback, width, depth, 0.0, true, rng);
            // Front boundary with a gap for the driveway.
            let v = self.frontage(side) + 0.3;
            let drive = 3.0;
            let len = (lot - drive - 0.5) as f32;
            let bp = self.place_off_road(sc - drive / 2.0, side * v, side);
            let kind = if rng.random_bool(0.8) {
                boundary
            } else {
                rng.random_range(0..4)
            };
            if self.clear_of_road(&[[bp.origin.x as f64, bp.origin.y as f64]], v - 0.2) {
                match kind {
                    0 => props::fence(&mut self.b, bp, len, rng),
                    1 => props::hedge(&mut self.b, bp, len, rng),
                    2 => props::wall(&mut self.b, bp, len, rng),
                    _ => {}
                }
            }
            // Yard: trees, bushes, sometimes a car in the driveway.
            for _ in 0..rng.random_range(0..3) {
                let vv = self.frontage(side) + rng.random_range(1.5..setback.max(2.0));
                let p = self.place_off_road(
                    sc + rng.random_range(-lot / 2.0..lot / 2.0),
                    side * vv,
                    side,
                );
                if self.clear_of_road(
                    &[[p.origin.x as f64, p.origin.y as f64]],
                    self.frontage(side),
                ) {
                    props::tree(&mut self.b, p.origin, rng);
                }
            }
            for _ in 0..rng.random_range(0..5) {
                let vv = self.frontage(side) + rng.random_range(0.8..setback.max(1.5) + 2.0);
                let p = self.place_off_road(
                    sc + rng.random_range(-lot / 2.0..lot / 2.0),
                    side * vv,
                    side,
                );
                if self.clear_of_road(
                    &[[p.origin.x as f64, p.origin.y as f64]],
                    self.frontage(side),
                ) {
                    props::bush(&mut self.b, p.origin, rng);
                }
            }
            if rng.random_bool(0.35) {
                let vv = self.frontage(side) + 3.0;
                let mut p = self.place_off_road(sc + lot / 2.0 - drive / 2.0, side * vv, side);
                p.yaw += std::f32::consts::FRAC_PI_2;
                if self.clear_of_road(
                    &[[p.origin.x as f64, p.origin.y as f64]],
                    self.frontage(side) + 0.5,
                ) {
                    props::vehicle(&mut self.b, p, VehicleKind::Car, rng);
                }
            }
            s += lot;
        }
    }

    fn open(&mut self, side: f64, start: f64, end: f64, rng: &mut impl Rng) {
        let f = self.frontage(side);
        if rng.random_bool(0.4) {
            let mut s = start;
            while s < end {
                let len = (end - s).min(20.0);
                let p = self.place_off_road(s + len / 2.0, side * (f + 0.5), side);
                if self.clear_of_road(&[[p.origin.x as f64, p.origin.y as f64]], f) {
                    props::fence(&mut self.b, p, len as f32, rng);
                }
                s += len;
            }
        }
        let n = ((end - start) / 12.0) as usize;
        for _ in 0..n {
            let s = rng.random_range(start..end);
            let vv = f + rng.random_range(2.0..45.0);
            let p = self.place_off_road(s, side * vv, side);
            if !self.clear_of_road(&[[p.origin.x as f64, p.origin.y as f64]], f + 1.0) {
                continue;
            }
            if rng.random_bool(0.5) {
                props::tree(&mut self.b, p.origin, rng);
            } else {
                props::bush(&mut self.b, p.origin, rng);
            }
        }
        // Distant buildings or sheds.
        let mut s = start;
        while s < end {
            let width = rng.random_range(10.0..40.0);
            if rng.random_bool(0.5) {
                let back = rng.random_range(25.0..60.0);
                let h = rng.random_range(4.0..15.0);
                self.try_building(side, s + width / 2.0, back, width, 15.0, h, false, rng);
            }
            s += width + rng.random_range(5.0..30.0);
        }
    }

    /// Trees, poles, signs, bins, people and bicycles on the sidewalk.
    fn sidewalk_furniture(
        &mut self,
        side: f64,
        start: f64,
        end: f64,
        kind: District,
        rng: &mut impl Rng,
    ) {
        let w = self.section.half_width;
        let ws = self.section.sidewalk_width(side);
        let tree_spacing = match kind {
            District::Urban if rng.random_bool(0.55) => Some(rng.random_range(7.0..14.0)),
            District::Residential if rng.random_bool(0.5) => Some(rng.random_range(9.0..20.0)),
            _ => None,
        };
        if let Some(step) = tree_spacing {
            let mut s = start + rng.random_range(0.0..step);
            while s < end {
                let p = self.place_off_road(s, side * (w + (ws * 0.5).min(1.2)), side);
                if self.clear_of_road(&[[p.origin.x as f64, p.origin.y as f64]], w + 0.5) {
                    props::tree(&mut self.b, p.origin, rng);
                }
                s += step * rng.random_range(0.8..1.2);
            }
        }
        let mut s = start + rng.random_range(0.0..30.0);
        while s < end {
            let p = self.place_off_road(s, side * (w + 0.4), side);
            if self.clear_of_road(&[[p.origin.x as f64, p.origin.y as f64]], w + 0.3) {
                props::pole(&mut self.b, p, rng);
            }
            s += rng.random_range(20.0..40.0);
        }
        let per_metre = match kind {
            District::Urban => 0.06,
            District::Residential => 0.025,
            District::Open => 0.008,
        };
        let n = ((end - start) * per_metre) as usize;
        for _ in 0..n {
            let s = rng.random_range(start..end);
            let vv = w + rng.random_range(0.4..ws - 0.3);
            let mut p = self.place_off_road(s, side * vv, side);
            if !self.clear_of_road(&[[p.origin.x as f64, p.origin.y as f64]], w + 0.3) {
                continue;
            }
            match rng.random_range(0..10) {
                0..=3 => {
                    p.yaw += rng.random_range(0.0..std::f32::consts::TAU);
                    props::pedestrian(&mut self.b, p, rng);
                }
                4 | 5 => props::sign(&mut self.b, p, rng),
                6 | 7 => props::furniture(&mut self.b, p, rng),
                _ => props::cyclist(&mut self.b, p, false, rng),
            }
        }
    }

    /// Parked cars along the curb where the road is wide enough.
    fn parked_cars(&mut self, side: f64, rng: &mut impl Rng) {
        let w = self.section.half_width;
        if w < 5.0 {
            return;
        }
        let occupancy = rng.random_range(0.4..0.85);
        let mut s = rng.random_range(0.0..5.0);
        while s < self.road.length() {
            let kind = if rng.random_bool(0.1) {
                VehicleKind::Van
            } else {
                VehicleKind::Car
            };
            let len = if kind == VehicleKind::Van { 5.6 } else { 4.9 };
            if self.district(side, s) != District::Open && rng.random_bool(occupancy) {
                let v = side * (w - 1.05 + rng.random_range(-0.15..0.15));
                let (q, yaw) = self.at(s + len / 2.0, v);
                let z = self.terrain.height(q[0], q[1]) + self.section.road_lift(v);
                let facing = if side > 0.0 {
                    yaw + std::f64::consts::PI
                } else {
                    yaw
                };
                let place = Place::new(
                    Self::v3(q, z),
                    (facing + rng.random_range(-0.04..0.04)) as f32,
                );
                props::vehicle(&mut self.b, place, kind, rng);
            }
            s += len + rng.random_range(0.6..3.0);
        }
    }
}
