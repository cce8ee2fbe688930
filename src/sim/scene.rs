//! A built scene: primitives with materials behind a BVH, and the ray cast a laser pulse makes.

use super::bvh::Bvh;
use super::material::{Interaction, Material};
use super::primitive::{Aabb, Ray, Shape, V3};

/// One primitive: its shape, its material, and the material of its front face (boxes only).
#[derive(Debug, Clone, PartialEq)]
pub struct Primitive {
    pub shape: Shape,
    pub material: u32,
    pub front_material: u32,
}

/// What a pulse came back from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Return {
    /// Distance along the ray, metres.
    pub t: f32,
    /// Surface normal facing the ray (for foliage and interior clutter: against the ray).
    pub normal: V3,
    pub material: u32,
    /// True when the return came from behind a window, not from the surface itself.
    pub interior: bool,
}

/// Primitives, materials and their BVH.
#[derive(Debug, Clone)]
pub struct Scene {
    pub primitives: Vec<Primitive>,
    pub materials: Vec<Material>,
    bvh: Bvh,
}

/// SplitMix64: a fast, well-mixed hash of a 64-bit key.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A uniform number in [0, 1) from a key.
#[inline]
pub fn unit(key: u64) -> f32 {
    (mix64(key) >> 40) as f32 / (1u64 << 24) as f32
}

/// Where and how the pulse keyed `key` returns from one primitive, if it does.
/// The draw depends only on (key, primitive), so traversal order never changes the result.
fn effective_hit(
    prim: &Primitive,
    materials: &[Material],
    prim_index: u32,
    ray: &Ray,
    key: u64,
) -> Option<Return> {
    let span = prim.shape.intersect(ray)?;
    let material = if span.front {
        prim.front_material
    } else {
        prim.material
    };
    let m = &materials[material as usize];
    let k = mix64(key ^ (prim_index as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93));
    let surface = Return {
        t: span.t_in,
        normal: span.normal,
        material,
        interior: false,
    };
    match m.interaction {
        Interaction::Solid => Some(surface),
        Interaction::Screen { coverage } => (unit(k) < coverage).then_some(surface),
        Interaction::Glass { reflect, interior } => {
            let u = unit(k);
            if u < reflect {
                Some(surface)
            } else if u < reflect + interior {
                // Clutter 0.5-4 m behind the pane, seen roughly head-on.
                Some(Return {
                    t: span.t_in + 0.5 + 3.5 * unit(k ^ 1),
                    normal: -ray.dir,
                    material,
                    interior: true,
                })
            } else {
                None
            }
        }
        Interaction::Foliage { mean_free_path } => {
            let depth = -mean_free_path * (1.0 - unit(k)).max(1e-7).ln();
            let t = span.t_in + depth;
            (t < span.t_out).then(|| {
                // Leaves face every way; a random tilt towards the sensor.
                let c = 0.2 + 0.8 * unit(k ^ 2);
                Return {
                    t,
                    normal: -ray.dir * c,
                    material,
                    interior: false,
                }
            })
        }
    }
}

impl Scene {
    pub fn new(primitives: Vec<Primitive>, materials: Vec<Material>) -> Self {
        let boxes: Vec<Aabb> = primitives.iter().map(|p| p.shape.aabb()).collect();
        let bvh = Bvh::build(&boxes);
        Self {
            primitives,
            materials,
            bvh,
        }
    }

    pub fn bvh_nodes(&self) -> usize {
        self.bvh.node_count()
    }

    /// The first return of the pulse keyed `key` within `t_max`.
    pub fn cast(&self, ray: &Ray, t_max: f32, key: u64) -> Option<Return> {
        let mut best: Option<Return> = None;
        self.bvh.closest(ray, t_max, |p, t_best| {
            let r = effective_hit(&self.primitives[p as usize], &self.materials, p, ray, key)?;
            if r.t < t_best {
                best = Some(r);
                Some(r.t)
            } else {
                None
            }
        })?;
        best
    }
}
