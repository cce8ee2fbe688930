//! Builders for street objects: buildings with detailed facades, houses, cars, trees, poles,
//! signs, people, cyclists, bushes, hedges, fences and walls.

use std::f32::consts::PI;

use rand::Rng;

use super::material::{Interaction, Material, SurfaceClass};
use super::primitive::{Shape, V3, yaw_axes};
use super::scene::{Primitive, Scene};

/// Collects primitives and materials, then builds the scene's BVH.
#[derive(Debug, Default)]
pub struct SceneBuilder {
    pub primitives: Vec<Primitive>,
    pub materials: Vec<Material>,
}

impl SceneBuilder {
    pub fn material(&mut self, m: Material) -> u32 {
        self.materials.push(m);
        (self.materials.len() - 1) as u32
    }

    pub fn add(&mut self, shape: Shape, material: u32) {
        self.add_fronted(shape, material, material);
    }

    /// A primitive whose front face (a box's local -y face) has its own material.
    pub fn add_fronted(&mut self, shape: Shape, material: u32, front_material: u32) {
        self.primitives.push(Primitive {
            shape,
            material,
            front_material,
        });
    }

    pub fn build(self) -> Scene {
        Scene::new(self.primitives, self.materials)
    }
}

/// A local frame on the ground: origin, and yaw of its local x axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Place {
    pub origin: V3,
    pub yaw: f32,
}

impl Place {
    pub fn new(origin: V3, yaw: f32) -> Self {
        Self { origin, yaw }
    }

    /// Local (x, y, z) to world.
    pub fn p(&self, x: f32, y: f32, z: f32) -> V3 {
        let (s, c) = self.yaw.sin_cos();
        self.origin + V3::new(c * x - s * y, s * x + c * y, z)
    }

    /// The local axis-aligned box [min, max] as a world shape.
    pub fn boxed(&self, min: V3, max: V3) -> Shape {
        let c = (min + max) * 0.5;
        Shape::yaw_box(self.p(c.x, c.y, c.z), self.yaw, (max - min) * 0.5)
    }

    pub fn ellipsoid(&self, center: V3, semi: V3) -> Shape {
        Shape::yaw_ellipsoid(self.p(center.x, center.y, center.z), self.yaw, semi)
    }

    /// A cylinder along local x (wheels turned sideways use this with a quarter turn).
    pub fn cylinder_x(&self, center: V3, radius: f32, half_len: f32) -> Shape {
        let axes = yaw_axes(self.yaw);
        Shape::Cylinder {
            center: self.p(center.x, center.y, center.z),
            axis: axes.row(0).transpose(),
            radius,
            half_len,
        }
    }

    pub fn cylinder_y(&self, center: V3, radius: f32, half_len: f32) -> Shape {
        let axes = yaw_axes(self.yaw);
        Shape::Cylinder {
            center: self.p(center.x, center.y, center.z),
            axis: axes.row(1).transpose(),
            radius,
            half_len,
        }
    }

    pub fn upright(&self, x: f32, y: f32, z0: f32, radius: f32, height: f32) -> Shape {
        Shape::upright_cylinder(self.p(x, y, z0), radius, height)
    }
}

fn v(x: f32, y: f32, z: f32) -> V3 {
    V3::new(x, y, z)
}

/// Facade parameters of a building's street face.
#[derive(Debug, Clone, Copy)]
pub struct Facade {
    pub floor_height: f32,
    pub window_width: f32,
    pub window_height: f32,
    pub sill: f32,
    pub recess: f32,
    pub windows_per_floor: usize,
    /// Index of the ground-floor opening that is a door.
    pub door: usize,
    /// Ground floor with large shop windows.
    pub shop: bool,
}

impl Facade {
    pub fn random(rng: &mut impl Rng, width: f32) -> Self {
        let window_width = rng.random_range(0.9..1.6);
        let pitch = rng.random_range(2.2..3.6f32).max(window_width + 0.6);
        let windows_per_floor = ((width / pitch).floor() as usize).max(1);
        Self {
            floor_height: rng.random_range(2.8..3.5),
            window_width,
            window_height: rng.random_range(1.2..1.7),
            sill: rng.random_range(0.8..1.0),
            recess: rng.random_range(0.12..0.35),
            windows_per_floor,
            door: rng.random_range(0..windows_per_floor),
            shop: rng.random_bool(0.3),
        }
    }
}

/// A building: `place` is the centre of its street face at ground level, local y pointing
/// into the building. Walls reach 1.5 m below ground so slopes leave no gaps.
pub fn building(
    b: &mut SceneBuilder,
    place: Place,
    width: f32,
    depth: f32,
    height: f32,
    facade: &Facade,
    rng: &mut impl Rng,
) {
    let wall = b.material(Material::solid(
        rng.random_range(0.22..0.55),
        SurfaceClass::Building,
    ));
    let glass = b.material(Material {
        interaction: Interaction::Glass {
            reflect: rng.random_range(0.15..0.4),
            interior: rng.random_range(0.1..0.3),
        },
        reflectance: rng.random_range(0.04..0.15),
        class: SurfaceClass::Building,
    });
    let door = b.material(Material::solid(
        rng.random_range(0.15..0.45),
        SurfaceClass::Building,
    ));
    let (hw, r) = (width / 2.0, facade.recess);
    b.add_fronted(
        place.boxed(v(-hw, r, -1.5), v(hw, depth, height)),
        wall,
        glass,
    );
    // The wall in front of the recessed panes: bands between floors, piers between windows.
    let n = facade.windows_per_floor;
    let pitch = width / n as f32;
    let ww = facade.window_width.min(pitch - 0.3);
    let floors = ((height / facade.floor_height).floor() as usize).max(1);
    let front = |x0: f32, x1: f32, z0: f32, z1: f32| place.boxed(v(x0, 0.0, z0), v(x1, r, z1));
    for f in 0..floors {
        let z0 = f as f32 * facade.floor_height;
        let (sill, wh) = if f == 0 && facade.shop {
            (0.4, (facade.floor_height - 0.8).max(1.5))
        } else {
            (facade.sill, facade.window_height)
        };
        let top = (z0 + sill + wh).min(height);
        let next = if f + 1 == floors {
            height
        } else {
            z0 + facade.floor_height
        };
        // Band above the windows up to the next floor (or the roof).
        if next > top {
            b.add(front(-hw, hw, top, next), wall);
        }
        let z_lo = if f == 0 { -1.5 } else { z0 };
        // Piers between openings.
        for i in 0..=n {
            let x0 = if i == 0 {
                -hw
            } else {
                -hw + pitch * (i as f32 - 0.5) + ww / 2.0
            };
            let x1 = if i == n {
                hw
            } else {
                -hw + pitch * (i as f32 + 0.5) - ww / 2.0
            };
            if x1 > x0 {
                b.add(front(x0, x1, z_lo, top), wall);
            }
        }
        // Sills under each opening; the ground floor's door opening gets a door instead.
        for i in 0..n {
            let xc = -hw + pitch * (i as f32 + 0.5);
            if f == 0 && i == facade.door && !facade.shop {
                let dh = 2.2f32.min(top);
                b.add(
                    place.boxed(v(xc - ww / 2.0, r * 0.5, -1.5), v(xc + ww / 2.0, r, dh)),
                    door,
                );
                continue;
            }
            b.add(front(xc - ww / 2.0, xc + ww / 2.0, z_lo, z0 + sill), wall);
        }
    }
}

/// A detached house with a pitched roof; `place` as for [`building`].
pub fn house(b: &mut SceneBuilder, place: Place, width: f32, depth: f32, rng: &mut impl Rng) {
    let floors = rng.random_range(1..=2usize);
    let wall_h = floors as f32 * rng.random_range(2.7..3.1);
    let mut facade = Facade::random(rng, width);
    facade.shop = false;
    facade.recess = rng.random_range(0.08..0.2);
    facade.floor_height = wall_h / floors as f32;
    building(b, place, width, depth, wall_h, &facade, rng);
    let roof = b.material(Material::solid(
        rng.random_range(0.1..0.35),
        SurfaceClass::Building,
    ));
    let rise = rng.random_range(1.5..3.5);
    let over = 0.4;
    let (hw, z) = (width / 2.0 + over, wall_h);
    let e0 = place.p(-hw, -over, z);
    let e1 = place.p(hw, -over, z);
    let b0 = place.p(-hw, depth + over, z);
    let b1 = place.p(hw, depth + over, z);
    let r0 = place.p(-hw, depth / 2.0, z + rise);
    let r1 = place.p(hw, depth / 2.0, z + rise);
    for (a, bb, c) in [
        (e0, e1, r1),
        (e0, r1, r0),
        (b0, b1, r1),
        (b0, r1, r0),
        (
            place.p(-width / 2.0, 0.0, z),
            place.p(-width / 2.0, depth, z),
            r0,
        ),
        (
            place.p(width / 2.0, 0.0, z),
            place.p(width / 2.0, depth, z),
            r1,
        ),
    ] {
        b.add(Shape::triangle(a, bb, c), roof);
    }
}

/// Vehicle body types.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VehicleKind {
    Car,
    Van,
}

/// A vehicle with rounded corners (boxes plus corner cylinders), a domed glass cabin and wheels.
/// `place` is the ground point under its centre, local x forward.
pub fn vehicle(b: &mut SceneBuilder, place: Place, kind: VehicleKind, rng: &mut impl Rng) {
    let (len, wid, body_top, cabin_h) = match kind {
        VehicleKind::Car => (
            rng.random_range(3.8..4.9),
            rng.random_range(1.7..1.9),
            rng.random_range(0.8..0.95),
            rng.random_range(0.45..0.6),
        ),
        VehicleKind::Van => (
            rng.random_range(4.8..5.6),
            rng.random_range(1.9..2.1),
            rng.random_range(1.1..1.3),
            rng.random_range(0.8..1.1),
        ),
    };
    // Paint: dark cars return little.
    let paint = b.material(Material::solid(
        rng.random_range(0.05..0.6),
        SurfaceClass::Vehicle,
    ));
    let glass = b.material(Material {
        interaction: Interaction::Glass {
            reflect: 0.35,
            interior: 0.35,
        },
        reflectance: 0.06,
        class: SurfaceClass::Vehicle,
    });
    let tyre = b.material(Material::solid(0.04, SurfaceClass::Vehicle));
    let plate = b.material(Material::solid(0.95, SurfaceClass::Vehicle));
    let (hl, hw) = (len / 2.0, wid / 2.0);
    let rc = 0.45f32.min(hw * 0.5);
    let z0 = 0.28;
    // Rounded rectangle in plan: two crossed boxes and four corner posts.
    b.add(
        place.boxed(v(-hl + rc, -hw, z0), v(hl - rc, hw, body_top)),
        paint,
    );
    b.add(
        place.boxed(v(-hl, -hw + rc, z0), v(hl, hw - rc, body_top)),
        paint,
    );
    for (sx, sy) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
        b.add(
            place.upright(sx * (hl - rc), sy * (hw - rc), z0, rc, body_top - z0),
            paint,
        );
    }
    // Rounded top of the body (bonnet and boot edges).
    b.add(
        place.ellipsoid(v(0.0, 0.0, body_top - 0.05), v(hl * 0.98, hw * 0.98, 0.16)),
        paint,
    );
    let (cab_len, cab_x) = match kind {
        VehicleKind::Car => (len * 0.28, -len * 0.05),
        VehicleKind::Van => (len * 0.42, -len * 0.05),
    };
    b.add(
        place.ellipsoid(v(cab_x, 0.0, body_top), v(cab_len, hw * 0.9, cabin_h)),
        glass,
    );
    b.add(
        place.ellipsoid(
            v(cab_x, 0.0, body_top + cabin_h * 0.82),
            v(cab_len * 0.8, hw * 0.82, cabin_h * 0.25),
        ),
        paint,
    );
    let wr = 0.31;
    for (sx, sy) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
        b.add(
            place.cylinder_y(v(sx * (hl - 0.85), sy * (hw - 0.12), wr), wr, 0.11),
            tyre,
        );
    }
    for sx in [1.0f32, -1.0] {
        b.add(
            place.boxed(
                v(sx * hl - 0.03, -0.26, 0.42),
                v(sx * hl + 0.03, 0.26, 0.54),
            ),
            plate,
        );
    }
}

/// A deciduous or conifer-like tree: trunk and one to three leafy crowns that scatter.
pub fn tree(b: &mut SceneBuilder, base: V3, rng: &mut impl Rng) {
    let trunk = b.material(Material::solid(
        rng.random_range(0.18..0.32),
        SurfaceClass::Vegetation,
    ));
    let leaves = b.material(Material::foliage(
        rng.random_range(0.25..0.5),
        rng.random_range(0.35..1.0),
    ));
    let trunk_h = rng.random_range(1.8..4.0);
    let r = rng.random_range(0.1..0.3);
    let crown_r: f32 = rng.random_range(1.5..4.0);
    let crown_h = crown_r * rng.random_range(0.9..1.5);
    b.add(
        Shape::upright_cylinder(base, r, trunk_h + crown_h * 0.8),
        trunk,
    );
    let yaw = rng.random_range(0.0..PI);
    let place = Place::new(base, yaw);
    let blobs = rng.random_range(1..=3usize);
    for i in 0..blobs {
        let off = if i == 0 {
            v(0.0, 0.0, 0.0)
        } else {
            v(
                rng.random_range(-0.5..0.5) * crown_r,
                rng.random_range(-0.5..0.5) * crown_r,
                rng.random_range(-0.3..0.3) * crown_h,
            )
        };
        let s = if i == 0 {
            1.0
        } else {
            rng.random_range(0.5..0.8)
        };
        b.add(
            place.ellipsoid(
                v(off.x, off.y, trunk_h + crown_h + off.z),
                v(
                    crown_r * s,
                    crown_r * s * rng.random_range(0.8..1.0),
                    crown_h * s,
                ),
            ),
            leaves,
        );
    }
}

/// A street lamp or utility pole facing the road along local -y.
pub fn pole(b: &mut SceneBuilder, place: Place, rng: &mut impl Rng) {
    let metal = b.material(Material::solid(
        rng.random_range(0.25..0.5),
        SurfaceClass::Pole,
    ));
    let h = rng.random_range(4.5..9.0);
    let r = rng.random_range(0.07..0.16);
    b.add(place.upright(0.0, 0.0, -0.2, r, h + 0.2), metal);
    if rng.random_bool(0.7) {
        // Lamp arm reaching over the road and the lamp head.
        let arm = rng.random_range(0.8..2.2);
        b.add(
            place.boxed(v(-0.05, -arm, h - 0.12), v(0.05, 0.0, h - 0.02)),
            metal,
        );
        b.add(
            place.boxed(v(-0.2, -arm - 0.3, h - 0.3), v(0.2, -arm + 0.2, h - 0.05)),
            metal,
        );
    }
}

/// A traffic sign on a thin post, plate facing along local -y (towards traffic).
pub fn sign(b: &mut SceneBuilder, place: Place, rng: &mut impl Rng) {
    let metal = b.material(Material::solid(0.35, SurfaceClass::Pole));
    let face = b.material(Material::solid(
        rng.random_range(0.8..1.0),
        SurfaceClass::Pole,
    ));
    let h = rng.random_range(2.0..2.8);
    b.add(place.upright(0.0, 0.0, -0.2, 0.035, h + 0.2), metal);
    let s = rng.random_range(0.3..0.45);
    if rng.random_bool(0.5) {
        b.add_fronted(
            place.boxed(v(-s, -0.06, h), v(s, -0.04, h + 2.0 * s)),
            metal,
            face,
        );
    } else {
        b.add(
            Shape::Cylinder {
                center: place.p(0.0, -0.05, h + s),
                axis: yaw_axes(place.yaw).row(1).transpose(),
                radius: s,
                half_len: 0.01,
            },
            face,
        );
    }
}

/// A standing pedestrian.
pub fn pedestrian(b: &mut SceneBuilder, place: Place, rng: &mut impl Rng) {
    let cloth = b.material(Material::solid(
        rng.random_range(0.1..0.5),
        SurfaceClass::Person,
    ));
    let skin = b.material(Material::solid(0.35, SurfaceClass::Person));
    let s = rng.random_range(0.9..1.08);
    for y in [-0.1f32, 0.1] {
        b.add(place.upright(0.0, y * s, 0.0, 0.07 * s, 0.85 * s), cloth);
    }
    b.add(
        place.ellipsoid(v(0.0, 0.0, 1.2 * s), v(0.14 * s, 0.24 * s, 0.38 * s)),
        cloth,
    );
    b.add(Shape::sphere(place.p(0.0, 0.0, 1.66 * s), 0.11 * s), skin);
}

/// A cyclist (or a parked bicycle without the rider), travelling along local x.
pub fn cyclist(b: &mut SceneBuilder, place: Place, rider: bool, rng: &mut impl Rng) {
    let frame = b.material(Material::solid(
        rng.random_range(0.2..0.5),
        SurfaceClass::Other,
    ));
    let wheel = b.material(Material {
        interaction: Interaction::Screen { coverage: 0.35 },
        reflectance: 0.2,
        class: SurfaceClass::Other,
    });
    for x in [-0.55f32, 0.55] {
        b.add(place.cylinder_y(v(x, 0.0, 0.34), 0.34, 0.02), wheel);
    }
    b.add(place.boxed(v(-0.5, -0.02, 0.4), v(0.5, 0.02, 0.7)), frame);
    b.add(place.boxed(v(0.45, -0.3, 0.95), v(0.5, 0.3, 1.0)), frame);
    if rider {
        let cloth = b.material(Material::solid(
            rng.random_range(0.1..0.5),
            SurfaceClass::Person,
        ));
        let rp = Place::new(place.p(-0.1, 0.0, 0.0), place.yaw);
        b.add(rp.ellipsoid(v(0.1, 0.0, 1.2), v(0.3, 0.2, 0.35)), cloth);
        b.add(Shape::sphere(rp.p(0.3, 0.0, 1.6), 0.12), cloth);
        for y in [-0.12f32, 0.12] {
            b.add(
                rp.boxed(v(-0.05, y - 0.06, 0.5), v(0.2, y + 0.06, 0.95)),
                cloth,
            );
        }
    }
}

/// A round bush of scattering leaves.
pub fn bush(b: &mut SceneBuilder, base: V3, rng: &mut impl Rng) {
    let m = b.material(Material::foliage(
        rng.random_range(0.25..0.5),
        rng.random_range(0.12..0.3),
    ));
    let r = rng.random_range(0.4..1.3);
    let h = r * rng.random_range(0.6..1.1);
    b.add(
        Shape::yaw_ellipsoid(
            base + V3::new(0.0, 0.0, h * 0.8),
            rng.random_range(0.0..PI),
            V3::new(r, r * rng.random_range(0.7..1.0), h),
        ),
        m,
    );
}

/// A hedge along local x from -len/2 to len/2.
pub fn hedge(b: &mut SceneBuilder, place: Place, len: f32, rng: &mut impl Rng) {
    let m = b.material(Material::foliage(
        rng.random_range(0.25..0.5),
        rng.random_range(0.1..0.25),
    ));
    let h = rng.random_range(0.8..2.2);
    let t = rng.random_range(0.5..1.0);
    b.add(place.boxed(v(-len / 2.0, 0.0, -0.3), v(len / 2.0, t, h)), m);
}

/// A fence along local x: posts and either a see-through panel or solid boards.
pub fn fence(b: &mut SceneBuilder, place: Place, len: f32, rng: &mut impl Rng) {
    let post = b.material(Material::solid(
        rng.random_range(0.2..0.45),
        SurfaceClass::Other,
    ));
    let panel = b.material(Material {
        interaction: Interaction::Screen {
            coverage: rng.random_range(0.3..0.9),
        },
        reflectance: rng.random_range(0.2..0.5),
        class: SurfaceClass::Other,
    });
    let h = rng.random_range(0.9..1.8);
    let n = (len / 2.5).ceil().max(1.0) as usize;
    for i in 0..=n {
        let x = -len / 2.0 + len * i as f32 / n as f32;
        b.add(
            place.boxed(v(x - 0.05, -0.05, -0.2), v(x + 0.05, 0.05, h + 0.1)),
            post,
        );
    }
    b.add(
        place.boxed(v(-len / 2.0, -0.02, 0.05), v(len / 2.0, 0.02, h)),
        panel,
    );
}

/// A solid garden or boundary wall along local x.
pub fn wall(b: &mut SceneBuilder, place: Place, len: f32, rng: &mut impl Rng) {
    let m = b.material(Material::solid(
        rng.random_range(0.25..0.5),
        SurfaceClass::Building,
    ));
    let h = rng.random_range(0.6..2.2);
    b.add(
        place.boxed(v(-len / 2.0, 0.0, -0.5), v(len / 2.0, 0.25, h)),
        m,
    );
}

/// Small street furniture: a bin, a bollard, a hydrant or an electrical cabinet.
pub fn furniture(b: &mut SceneBuilder, place: Place, rng: &mut impl Rng) {
    let m = b.material(Material::solid(
        rng.random_range(0.15..0.5),
        SurfaceClass::Other,
    ));
    match rng.random_range(0..4) {
        0 => b.add(place.boxed(v(-0.3, -0.3, 0.0), v(0.3, 0.3, 1.05)), m),
        1 => b.add(place.upright(0.0, 0.0, -0.1, 0.1, 1.0), m),
        2 => b.add(place.upright(0.0, 0.0, -0.1, 0.15, 0.85), m),
        _ => b.add(place.boxed(v(-0.6, -0.25, 0.0), v(0.6, 0.25, 1.4)), m),
    }
}

/// Orientation helper: yaw of a frame whose local y points from the road outward on `side`.
pub fn facing_away(tangent_yaw: f32, side: f32) -> f32 {
    if side > 0.0 {
        tangent_yaw
    } else {
        tangent_yaw + PI
    }
}
