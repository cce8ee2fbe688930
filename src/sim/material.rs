//! Surface materials: how a surface returns a laser pulse, and its reflectance.

/// What a surface is, for statistics and labels (ground versus everything else).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SurfaceClass {
    Road,
    Sidewalk,
    Terrain,
    Building,
    Vegetation,
    Vehicle,
    Pole,
    Person,
    Other,
}

impl SurfaceClass {
    /// Road, sidewalk and terrain are ground.
    pub fn is_ground(self) -> bool {
        matches!(self, Self::Road | Self::Sidewalk | Self::Terrain)
    }
}

/// How a pulse interacts with a surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Interaction {
    /// Opaque: returns at the surface.
    Solid,
    /// Window glass: reflects with `reflect`, returns from clutter behind it with `interior`,
    /// else the pulse is lost.
    Glass { reflect: f32, interior: f32 },
    /// A surface with holes (picket fence, railing): returns with probability `coverage`.
    Screen { coverage: f32 },
    /// A volume of leaves: returns at an exponentially distributed depth, or passes through.
    Foliage { mean_free_path: f32 },
}

/// A material: interaction, diffuse reflectance (KITTI reflectance scale 0..1) and class.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    pub interaction: Interaction,
    pub reflectance: f32,
    pub class: SurfaceClass,
}

impl Material {
    pub fn solid(reflectance: f32, class: SurfaceClass) -> Self {
        Self {
            interaction: Interaction::Solid,
            reflectance,
            class,
        }
    }

    pub fn foliage(reflectance: f32, mean_free_path: f32) -> Self {
        Self {
            interaction: Interaction::Foliage { mean_free_path },
            reflectance,
            class: SurfaceClass::Vegetation,
        }
    }
}
