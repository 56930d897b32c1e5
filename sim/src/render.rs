//! Stereo renderer: a pinhole pair with ZED geometry, ray cast per pixel against the scene.
//!
//! The world is 2.5-D: every solid is a vertical prism (walls, boxes, cylinders, people) between a
//! floor and a ceiling plane. A camera ray is split into its horizontal direction and its slope.
//! Per frame and per eye, the horizontal directions are cast once, object by object, into a fine
//! fan of bins (twice the image width): each bin gets the sorted list of prisms it crosses, up to
//! the first floor-to-ceiling wall. Each pixel then walks its bin's short list with its own slope
//! and finds the exact height at which it meets a side, a top, a bottom, the floor or the ceiling.
//! Camera tilt is exact: the per-pixel bin and slope are precomputed from the mounting.

use crate::geometry::{Shape, Vec2, wrap_angle};
use crate::scene::{Material, Scene, Surface};

/// Most prisms one bin keeps (nearest first).
const MAX_SPANS: usize = 16;

/// Intrinsics and mounting of one eye (both eyes share them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraModel {
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// Horizontal focal length (px).
    pub fx: f32,
    /// Vertical focal length (px).
    pub fy: f32,
    /// Principal point, column (px).
    pub cx: f32,
    /// Principal point, row (px).
    pub cy: f32,
    /// Distance between the two optical centres (m).
    pub baseline_m: f32,
    /// Optical centre height above the floor (m).
    pub height_m: f32,
    /// Downward tilt (rad).
    pub tilt_rad: f32,
    /// Forward offset of the optical centres from the robot centre (m).
    pub forward_m: f32,
}

impl CameraModel {
    /// ZED geometry at `width`×`height`: fx scaled with the width (≈350 px at 672), square pixels,
    /// principal point at the centre, baseline 0.12 m.
    pub fn zed(width: u32, height: u32, height_m: f32, tilt_rad: f32) -> Self {
        let fx = ms3l_schemas::limits::zed::fx_for_width(width);
        Self {
            width,
            height,
            fx,
            fy: fx,
            cx: width as f32 / 2.0,
            cy: height as f32 / 2.0,
            baseline_m: ms3l_schemas::limits::zed::BASELINE_M,
            height_m,
            tilt_rad,
            forward_m: 0.1,
        }
    }

    /// Pixels per image (width × height).
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Optical centres of the left and right eye in the world for a robot pose.
    pub fn eyes(&self, position: Vec2, yaw: f32) -> (Vec2, Vec2) {
        let fwd = Vec2::from_angle(yaw);
        let left = fwd.perp();
        let centre = position + fwd * self.forward_m;
        (centre + left * (self.baseline_m / 2.0), centre - left * (self.baseline_m / 2.0))
    }
}

/// A moving prism (a pedestrian) for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DynamicBody {
    /// Centre on the floor plan (m).
    pub position: Vec2,
    /// Radius (m).
    pub radius: f32,
    /// Top above the floor (m).
    pub height: f32,
    /// Clothing colour, linear RGB in [0, 1].
    pub colour: [f32; 3],
}

#[derive(Debug, Clone, Copy, Default)]
struct PixelRay {
    bin: u32,
    /// dz per metre of horizontal travel.
    slope: f32,
    /// Optical-axis depth per metre of horizontal travel.
    depth_per_t: f32,
    /// Horizontal distance at which the ray meets the floor or the ceiling (∞ when level).
    t_plane: f32,
    /// The pixel's own horizontal direction in the robot frame. Floors and table tops are
    /// textured at the exact point (the bin's direction would smear them into radial streaks).
    dir: Vec2,
}

#[derive(Debug, Clone, Copy, Default)]
struct Span {
    t_in: f32,
    t_out: f32,
    z0: f32,
    z1: f32,
    /// Texture coordinate along the side at entry (m).
    u: f32,
    /// Light on the entry side (illumination at the entry point × the side's orientation), so
    /// wall pixels need no light lookup of their own.
    shade: f32,
    /// Index into the frame's surface table.
    surface: u32,
}

/// What a pixel saw (left eye): used by the depth model.
pub const SURFACE_NONE: u8 = 255;

/// The renderer keeps every buffer between frames: rendering allocates nothing.
#[derive(Clone)]
pub struct Renderer {
    camera: CameraModel,
    rays: Vec<PixelRay>,
    bin_dirs: Vec<Vec2>,
    phi_min: f32,
    bin_width: f32,
    spans: Vec<Span>,
    counts: Vec<u8>,
    cutoff: Vec<f32>,
    world_dirs: Vec<Vec2>,
    /// (cos, sin) of the yaw of the frame being rendered.
    yaw_rotation: Vec2,
    surfaces: Vec<(Surface, u32)>,
    light: LightMap,
    ceiling_height: f32,
    floor: Surface,
    ceiling: Surface,
    /// Material per left-eye pixel of the last frame (`Material as u8`, or SURFACE_NONE).
    pub materials: Vec<u8>,
    /// Sensor noise per channel in grey levels; a frame reads it at a seed-dependent offset.
    noise: Vec<[f32; 3]>,
}

const NOISE_LEN: usize = 1 << 12;

impl Renderer {
    /// Precomputes every pixel's ray for `camera` and the scene's light map.
    pub fn new(camera: CameraModel, scene: &Scene) -> Self {
        let (sin_t, cos_t) = camera.tilt_rad.sin_cos();
        let mut rays = Vec::with_capacity(camera.pixels());
        let mut phis = Vec::with_capacity(camera.pixels());
        // Camera frame: x right, y down, z forward; robot frame: forward, left, up.
        for v in 0..camera.height {
            for u in 0..camera.width {
                let x = (u as f32 + 0.5 - camera.cx) / camera.fx;
                let y = (v as f32 + 0.5 - camera.cy) / camera.fy;
                let forward = cos_t - y * sin_t;
                let up = -y * cos_t - sin_t;
                let left = -x;
                let hlen = (forward * forward + left * left).sqrt();
                phis.push(left.atan2(forward));
                let slope = up / hlen;
                let t_plane = if slope < -1e-6 {
                    -camera.height_m / slope
                } else if slope > 1e-6 {
                    (scene.ceiling_height_m - camera.height_m) / slope
                } else {
                    f32::INFINITY
                };
                let dir = Vec2::new(forward / hlen, left / hlen);
                rays.push(PixelRay { bin: 0, slope, depth_per_t: 1.0 / hlen, t_plane, dir });
            }
        }
        let phi_min = phis.iter().copied().fold(f32::MAX, f32::min);
        let phi_max = phis.iter().copied().fold(f32::MIN, f32::max);
        let bins = (camera.width as usize * 2).max(64);
        let bin_width = (phi_max - phi_min) / (bins - 1) as f32;
        for (r, phi) in rays.iter_mut().zip(&phis) {
            r.bin = (((phi - phi_min) / bin_width).round() as usize).min(bins - 1) as u32;
        }
        let bin_dirs =
            (0..bins).map(|b| Vec2::from_angle(phi_min + b as f32 * bin_width)).collect();
        Self {
            camera,
            rays,
            bin_dirs,
            phi_min,
            bin_width,
            spans: vec![Span::default(); bins * MAX_SPANS],
            counts: vec![0; bins],
            cutoff: vec![f32::INFINITY; bins],
            world_dirs: vec![Vec2::default(); bins],
            yaw_rotation: Vec2::new(1.0, 0.0),
            surfaces: Vec::with_capacity(scene.solids.len() + 64),
            light: LightMap::new(scene),
            ceiling_height: scene.ceiling_height_m,
            floor: scene.floor,
            ceiling: scene.ceiling,
            materials: vec![SURFACE_NONE; camera.pixels()],
            noise: (0..NOISE_LEN as u32)
                .map(|i| {
                    let h = hash3(i, 0x51ed_27a5, 11);
                    // +0.5 so that truncation below rounds.
                    [0, 8, 16].map(|s| ((h >> s) & 7) as f32 - 3.0)
                })
                .collect(),
        }
    }

    /// The camera it renders for.
    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }

    /// Renders both eyes for a robot pose. `left`/`right` are packed RGB8, `depth` the true
    /// optical-axis depth of the left eye (m; +∞ where the ray leaves the scene). `noise_seed`
    /// varies the sensor noise per frame (deterministically).
    #[allow(clippy::too_many_arguments)]
    pub fn render(
        &mut self,
        scene: &Scene,
        bodies: &[DynamicBody],
        position: Vec2,
        yaw: f32,
        noise_seed: u32,
        left: &mut [u8],
        right: &mut [u8],
        depth: &mut [f32],
    ) {
        self.render_left(scene, bodies, position, yaw, noise_seed, left, depth);
        self.render_right(scene, bodies, position, yaw, noise_seed, right);
    }

    /// The left eye and its true depth.
    #[allow(clippy::too_many_arguments)]
    pub fn render_left(
        &mut self,
        scene: &Scene,
        bodies: &[DynamicBody],
        position: Vec2,
        yaw: f32,
        noise_seed: u32,
        left: &mut [u8],
        depth: &mut [f32],
    ) {
        let (eye, _) = self.camera.eyes(position, yaw);
        self.cast_bins(scene, bodies, eye, yaw);
        self.shade(eye, noise_seed, left, Some(depth));
    }

    /// The right eye (RGB only; its noise is independent of the left eye's).
    pub fn render_right(
        &mut self,
        scene: &Scene,
        bodies: &[DynamicBody],
        position: Vec2,
        yaw: f32,
        noise_seed: u32,
        right: &mut [u8],
    ) {
        let (_, eye) = self.camera.eyes(position, yaw);
        self.cast_bins(scene, bodies, eye, yaw);
        self.shade(eye, noise_seed ^ 0x5bd1_e995, right, None);
    }

    fn cast_bins(&mut self, scene: &Scene, bodies: &[DynamicBody], eye: Vec2, yaw: f32) {
        self.counts.fill(0);
        self.cutoff.fill(f32::INFINITY);
        self.yaw_rotation = Vec2::from_angle(yaw);
        for (w, d) in self.world_dirs.iter_mut().zip(&self.bin_dirs) {
            *w = d.rotate(yaw);
        }
        self.surfaces.clear();
        let key = Vec2::new(0.6, 0.8);
        for solid in &scene.solids {
            let id = self.surfaces.len() as u32;
            self.surfaces.push((solid.surface, id));
            self.insert_shape(&solid.shape, solid.z0, solid.z1, id, eye, yaw, key);
        }
        for (i, b) in bodies.iter().enumerate() {
            let id = self.surfaces.len() as u32;
            self.surfaces.push((
                Surface { material: Material::Clothing, colour: b.colour },
                1000 + i as u32,
            ));
            self.insert_shape(
                &Shape::Circle { c: b.position, r: b.radius },
                0.0,
                b.height,
                id,
                eye,
                yaw,
                key,
            );
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn insert_shape(
        &mut self,
        shape: &Shape,
        z0: f32,
        z1: f32,
        surface: u32,
        eye: Vec2,
        yaw: f32,
        key: Vec2,
    ) {
        let bins = self.counts.len();
        let Some((b0, b1)) = self.bin_range(shape, eye, yaw) else { return };
        let full_height = z0 <= 0.0 && z1 >= self.ceiling_height;
        for b in b0..=b1 {
            let dir = self.world_dirs[b];
            let Some(hit) = shape.ray(eye, dir) else { continue };
            if hit.t_in >= self.cutoff[b] {
                continue;
            }
            let shade = (0.8 + 0.2 * hit.normal.dot(key)) * self.light.at(eye + dir * hit.t_in);
            let span = Span { t_in: hit.t_in, t_out: hit.t_out, z0, z1, u: hit.u, shade, surface };
            let base = b * MAX_SPANS;
            let n = self.counts[b] as usize;
            // Insertion sort by distance; drop the farthest when full.
            let mut pos = n;
            while pos > 0 && self.spans[base + pos - 1].t_in > span.t_in {
                pos -= 1;
            }
            if pos >= MAX_SPANS {
                continue;
            }
            let end = n.min(MAX_SPANS - 1);
            self.spans.copy_within(base + pos..base + end, base + pos + 1);
            self.spans[base + pos] = span;
            let mut count = end + 1;
            if full_height {
                // Nothing behind a floor-to-ceiling wall can be seen.
                self.cutoff[b] = span.t_in;
                count = pos + 1;
            }
            self.counts[b] = count as u8;
        }
        debug_assert!(b1 < bins);
    }

    /// The bins whose directions may meet `shape`, from its angular extent seen from `eye`.
    fn bin_range(&self, shape: &Shape, eye: Vec2, yaw: f32) -> Option<(usize, usize)> {
        let bins = self.counts.len();
        let (lo, hi) = match *shape {
            Shape::Circle { c, r } => {
                let rel = c - eye;
                let d = rel.length();
                if d <= r {
                    return Some((0, bins - 1));
                }
                let centre = wrap_angle(rel.angle() - yaw);
                let half = (r / d).asin();
                (centre - half, centre + half)
            }
            _ => {
                let (pts, n) = shape.outline();
                let (bmin, bmax) = shape.bounds();
                let inside_bounds =
                    eye.x >= bmin.x && eye.x <= bmax.x && eye.y >= bmin.y && eye.y <= bmax.y;
                if inside_bounds
                    && matches!(shape, Shape::Rect { .. })
                    && shape.closest(eye).1 == 0.0
                {
                    return None; // inside a box: nothing sensible to draw
                }
                let first = wrap_angle((pts[0] - eye).angle() - yaw);
                let (mut lo, mut hi) = (first, first);
                for p in &pts[1..n] {
                    let a = first + wrap_angle((*p - eye).angle() - yaw - first);
                    lo = lo.min(a);
                    hi = hi.max(a);
                }
                (lo, hi)
            }
        };
        let phi_max = self.phi_min + self.bin_width * (bins - 1) as f32;
        // Try the interval and its 2π shifts against the field of view.
        for shift in [0.0, std::f32::consts::TAU, -std::f32::consts::TAU] {
            let (a, b) = (lo + shift, hi + shift);
            if b < self.phi_min || a > phi_max {
                continue;
            }
            let b0 = ((a - self.phi_min) / self.bin_width).floor().max(0.0) as usize;
            let b1 = (((b - self.phi_min) / self.bin_width).ceil() as usize).min(bins - 1);
            return Some((b0, b1));
        }
        None
    }

    fn shade(&mut self, eye: Vec2, seed: u32, rgb: &mut [u8], mut depth: Option<&mut [f32]>) {
        let h = self.camera.height_m;
        let offset = (seed as usize).wrapping_mul(7919) & (NOISE_LEN - 1);
        // Rotation of the robot frame into the world, for the pixels' own directions.
        let (rot_c, rot_s) = (self.yaw_rotation.x, self.yaw_rotation.y);
        let record_materials = depth.is_some();
        for (i, (ray, px)) in self.rays.iter().zip(rgb.chunks_exact_mut(3)).enumerate() {
            let b = ray.bin as usize;
            let k = ray.slope;
            let t_plane = ray.t_plane;
            let spans = &self.spans[b * MAX_SPANS..b * MAX_SPANS + self.counts[b] as usize];
            let mut hit: Option<(f32, Surface, u32, f32, f32, f32, bool)> = None; // t, surface, id, u, v, shade, horizontal
            for s in spans {
                if t_plane <= s.t_in {
                    break;
                }
                let z_in = h + k * s.t_in;
                let (surface, id) = self.surfaces[s.surface as usize];
                if z_in >= s.z0 && z_in <= s.z1 {
                    hit = Some((s.t_in, surface, id, s.u, z_in, s.shade, false));
                    break;
                }
                // Tops and bottoms are lit per pixel; `shade` below is their orientation only.
                if z_in > s.z1 && k < 0.0 {
                    let t = (s.z1 - h) / k;
                    if t <= s.t_out {
                        hit = Some((t, surface, id, 0.0, 0.0, 1.0, true));
                        break;
                    }
                } else if z_in < s.z0 && k > 0.0 {
                    let t = (s.z0 - h) / k;
                    if t <= s.t_out {
                        hit = Some((t, surface, id, 0.0, 0.0, 0.55, true));
                        break;
                    }
                }
            }
            let dir = Vec2::new(
                rot_c * ray.dir.x - rot_s * ray.dir.y,
                rot_s * ray.dir.x + rot_c * ray.dir.y,
            );
            let (t, colour, material) = match hit {
                Some((t, surface, id, u, v, shade, horizontal)) => {
                    let (albedo, l) = if horizontal {
                        let p = eye + dir * t;
                        (texture(surface, id, p.x, p.y), self.light.at(p) * shade)
                    } else {
                        (texture(surface, id, u, v), shade)
                    };
                    (t, [albedo[0] * l, albedo[1] * l, albedo[2] * l], surface.material as u8)
                }
                None if t_plane.is_finite() => {
                    let p = eye + dir * t_plane;
                    let (surface, shade) =
                        if k < 0.0 { (self.floor, 1.0) } else { (self.ceiling, 0.9) };
                    let albedo = texture(surface, u32::MAX, p.x, p.y);
                    let l = self.light.at(p) * shade;
                    (t_plane, [albedo[0] * l, albedo[1] * l, albedo[2] * l], surface.material as u8)
                }
                None => (f32::INFINITY, [0.02, 0.02, 0.03], SURFACE_NONE),
            };
            if let Some(d) = depth.as_deref_mut() {
                d[i] = t * ray.depth_per_t;
            }
            if record_materials {
                self.materials[i] = material;
            }
            // Sensor noise: ±3.5 levels per channel, from a table read at a per-frame, per-eye
            // offset (a hash per pixel costs more than the rest of the shading).
            let n = &self.noise[(i + offset) & (NOISE_LEN - 1)];
            for ((out, value), noise) in px.iter_mut().zip(colour).zip(n) {
                *out = to_byte(value * 255.0 + noise);
            }
        }
    }
}

/// 1.5·2²³: adding it to a float of magnitude < 2²² leaves the value, rounded to an integer, in
/// the low mantissa bits. Three instructions instead of Rust's saturating conversion (which costs
/// several more and runs ten million times per frame here), and no undefined behaviour for any
/// input: a NaN or huge value just yields some integer.
const ROUND_MAGIC: f32 = 12_582_912.0;

/// Clamp that compiles to one `maxss` and one `minss` (`f32::clamp` carries NaN handling this
/// loop does not need: a NaN here only makes one wrong pixel).
#[inline(always)]
fn clamp_fast(x: f32, lo: f32, hi: f32) -> f32 {
    let x = if x > lo { x } else { lo };
    if x < hi { x } else { hi }
}

/// A grey level to a byte (rounded, clamped to 0–255).
#[inline(always)]
fn to_byte(x: f32) -> u8 {
    (clamp_fast(x, 0.0, 255.0) + ROUND_MAGIC).to_bits() as u8
}

/// `floor(x)` for |x| < 2²² (texture and grid coordinates), without a libm call or saturation
/// checks. At exact integers it may return x − 1; textures do not care.
#[inline(always)]
fn ifloor(x: f32) -> i32 {
    ((x - 0.5 + ROUND_MAGIC).to_bits() as i32).wrapping_sub(ROUND_MAGIC.to_bits() as i32)
}

/// Fractional part in [0, 1) of `x` and its integer part.
#[inline(always)]
fn split(x: f32) -> (i32, f32) {
    let i = ifloor(x);
    (i, x - i as f32)
}

/// Integer hash of three values (fast, well mixed).
#[inline(always)]
pub fn hash3(a: u32, b: u32, c: u32) -> u32 {
    let mut h =
        a.wrapping_mul(0x9e37_79b1) ^ b.wrapping_mul(0x85eb_ca77) ^ c.wrapping_mul(0xc2b2_ae3d);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2c1b_3c6d);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297a_2d39);
    h ^ (h >> 15)
}

/// 256 × 256 static noise in [0, 1), for fine speckle (carpet, fabric, tile grain).
static SPECKLE: std::sync::LazyLock<Vec<f32>> = std::sync::LazyLock::new(|| {
    (0..65536u32).map(|i| unit(hash3(i & 255, i >> 8, 0x2545))).collect()
});

#[inline(always)]
fn speckle(u: f32, v: f32) -> f32 {
    SPECKLE[((ifloor(v) & 255) << 8 | (ifloor(u) & 255)) as usize]
}

#[inline(always)]
fn unit(h: u32) -> f32 {
    (h & 0xffff) as f32 / 65535.0
}

/// Albedo of a surface at texture coordinates (`u` along the surface, `v` height; or floor x/y).
#[inline(always)]
fn texture(surface: Surface, id: u32, u: f32, v: f32) -> [f32; 3] {
    let c = surface.colour;
    let scale = |k: f32| [c[0] * k, c[1] * k, c[2] * k];
    match surface.material {
        Material::Paint | Material::Metal => c,
        Material::Glass => scale(0.85 + 0.05 * v),
        Material::Poster => {
            // Sheets of 0.4 × 0.5 m in random colours, covered with fine print.
            let sheet = hash3(ifloor(u * 2.5) as u32, ifloor(v * 2.0) as u32, id);
            let base = [unit(sheet), unit(sheet >> 5), unit(sheet >> 10)];
            let ink = if hash3(ifloor(u * 50.0) as u32, ifloor(v * 66.7) as u32, sheet) & 3 == 0 {
                0.25
            } else {
                1.0
            };
            [base[0] * ink, base[1] * ink, base[2] * ink]
        }
        Material::Brick => {
            let (row, fv) = split(v * (1.0 / 0.075));
            let offset = if row & 1 == 0 { 0.0 } else { 0.5 };
            let (col, fu) = split(u * (1.0 / 0.22) + offset);
            if fu < 0.055 || fv < 0.16 {
                [0.75, 0.73, 0.68]
            } else {
                scale(0.75 + 0.4 * unit(hash3(col as u32, row as u32, 7)))
            }
        }
        Material::Door => {
            let (_, fu) = split(u * (1.0 / 0.9));
            if !(0.055..=0.945).contains(&fu) || v > 2.0 { scale(0.6) } else { c }
        }
        Material::Wood => {
            // Grain: a triangle wave across the board, phase-shifted per piece.
            let (_, f) = split(u * 6.0 + v * 0.5 + unit(id) * 10.0);
            scale(0.85 + 0.3 * (f - 0.5).abs())
        }
        Material::Fabric | Material::Carpet => {
            scale(0.8 + 0.35 * speckle(u * 100.0 + (id % 251) as f32 * 17.0, v * 100.0))
        }
        Material::Tiles => {
            let (tu, fu) = split(u * 2.0);
            let (tv, fv) = split(v * 2.0);
            if fu < 0.02 || fv < 0.02 {
                scale(0.6)
            } else {
                let tile = speckle(tu as f32 * 37.0, tv as f32 * 11.0);
                let speck = speckle(u * 50.0, v * 50.0);
                scale(0.85 + 0.1 * tile + 0.12 * speck)
            }
        }
        Material::Ceiling => {
            let (_, fu) = split(u * (1.0 / 0.6));
            let (_, fv) = split(v * (1.0 / 0.6));
            if fu < 0.025 || fv < 0.025 { scale(0.7) } else { c }
        }
        Material::Clothing => {
            // Trousers below the hips, a shirt with a stripe above.
            if v < 0.85 {
                [0.12, 0.12, 0.18]
            } else if split(v * 8.0).1 < 0.2 {
                scale(0.6)
            } else {
                c
            }
        }
    }
}

/// Illumination over the floor plan: ambient plus ceiling lights, on a 0.25 m grid.
#[derive(Clone)]
struct LightMap {
    origin: Vec2,
    inv_cell: f32,
    nx: usize,
    ny: usize,
    values: Vec<f32>,
}

impl LightMap {
    fn new(scene: &Scene) -> Self {
        let (lo, hi) = scene.bounds();
        let cell = 0.25;
        let origin = Vec2::new(lo.x - 1.0, lo.y - 1.0);
        let nx = (((hi.x - lo.x) + 2.0) / cell).ceil() as usize + 1;
        let ny = (((hi.y - lo.y) + 2.0) / cell).ceil() as usize + 1;
        let h2 = scene.ceiling_height_m * scene.ceiling_height_m;
        let mut values = vec![0.0; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let p = origin + Vec2::new(i as f32 * cell, j as f32 * cell);
                let mut l = scene.ambient;
                for light in &scene.lights {
                    let d2 = (p - light.position).dot(p - light.position);
                    l += light.intensity * h2 / (h2 + d2) * 0.6;
                }
                if scene.lights.is_empty() {
                    l = 0.9;
                }
                values[j * nx + i] = l.min(1.3);
            }
        }
        Self { origin, inv_cell: 1.0 / cell, nx, ny, values }
    }

    /// Light at `p`, bilinear between grid points (a blocky light map would paint a texture on
    /// plain walls that stereo matching could lock on to); clamped at the edges.
    #[inline(always)]
    fn at(&self, p: Vec2) -> f32 {
        let fx = clamp_fast((p.x - self.origin.x) * self.inv_cell, 0.0, (self.nx - 2) as f32);
        let fy = clamp_fast((p.y - self.origin.y) * self.inv_cell, 0.0, (self.ny - 2) as f32);
        let (i, tx) = split(fx);
        let (j, ty) = split(fy);
        let k = j as usize * self.nx + i as usize;
        let (a, b) = (self.values[k], self.values[k + 1]);
        let (c, d) = (self.values[k + self.nx], self.values[k + self.nx + 1]);
        let top = a + (b - a) * tx;
        let bottom = c + (d - c) * tx;
        top + (bottom - top) * ty
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene;

    fn wall_scene(material: &str) -> Scene {
        scene::from_str(
            "wall.toml",
            &format!(
                r#"
[[walls]]
points = [[3, -20], [3, 20]]
material = "{material}"
[[lights]]
position = [1, 0]
[route]
waypoints = [[0, 0], [1, 0]]
[[starts]]
pose = [0, 0, 0]
direction = "normal"
"#
            ),
        )
        .unwrap()
    }

    #[test]
    fn depth_of_a_wall_matches_geometry() {
        let scene = wall_scene("brick");
        let cam = CameraModel::zed(672, 376, 0.35, 0.0);
        let mut r = Renderer::new(cam, &scene);
        let n = cam.pixels();
        let (mut l, mut rr, mut d) = (vec![0; n * 3], vec![0; n * 3], vec![0.0; n]);
        r.render(&scene, &[], Vec2::new(0.0, 0.0), 0.0, 1, &mut l, &mut rr, &mut d);
        // Wall plane x = 3, eyes at x = 0.1: optical-axis depth 2.9 m on every wall pixel.
        let row = 188;
        for u in [10usize, 200, 336, 500, 660] {
            let z = d[row * 672 + u];
            assert!((z - 2.9).abs() < 0.01, "u {u}: {z}");
        }
        // Below the horizon the floor: depth = h / tan(angle below the axis) = h·fy/(v − cy).
        let v = 370usize;
        let z = d[v * 672 + 336];
        let expected = 0.35 * cam.fy / (v as f32 + 0.5 - cam.cy);
        assert!((z - expected).abs() / expected < 0.01, "floor {z} vs {expected}");
        assert_eq!(r.materials[row * 672 + 336], Material::Brick as u8);
    }

    #[test]
    fn tilt_moves_the_horizon_down_the_image() {
        let scene = wall_scene("paint");
        let level = CameraModel::zed(128, 128, 0.35, 0.0);
        let tilted = CameraModel::zed(128, 128, 0.35, 10f32.to_radians());
        let floor_rows = |cam: CameraModel| {
            let mut r = Renderer::new(cam, &scene);
            let n = cam.pixels();
            let (mut l, mut rr, mut d) = (vec![0; n * 3], vec![0; n * 3], vec![0.0; n]);
            r.render(&scene, &[], Vec2::new(0.0, 0.0), 0.0, 1, &mut l, &mut rr, &mut d);
            (0..128).filter(|v| r.materials[v * 128 + 64] == Material::Tiles as u8).count()
        };
        assert!(floor_rows(tilted) > floor_rows(level));
    }

    #[test]
    fn a_pedestrian_occludes_the_wall() {
        let scene = wall_scene("paint");
        let cam = CameraModel::zed(128, 128, 0.35, 0.0);
        let mut r = Renderer::new(cam, &scene);
        let n = cam.pixels();
        let (mut l, mut rr, mut d) = (vec![0; n * 3], vec![0; n * 3], vec![0.0; n]);
        let person = DynamicBody {
            position: Vec2::new(1.6, 0.0),
            radius: 0.25,
            height: 1.7,
            colour: [0.8, 0.1, 0.1],
        };
        r.render(&scene, &[person], Vec2::new(0.0, 0.0), 0.0, 1, &mut l, &mut rr, &mut d);
        let centre = 64 * 128 + 64;
        assert!((d[centre] - 1.25).abs() < 0.02, "{}", d[centre]);
        assert_eq!(r.materials[centre], Material::Clothing as u8);
    }
}
