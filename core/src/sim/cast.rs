//! Ray casting helpers shared by the radar and lidar models: ray/oriented-box
//! intersection (2D and 3D slab tests) and an angular sector index for
//! culling objects per beam direction.

use nalgebra::{Vector2, Vector3};

/// Result of a ray/box intersection: entry and exit distances along the
/// (unit) ray and the cosine between the ray and the entry face normal.
#[derive(Debug, Clone, Copy)]
pub struct Hit {
    pub t_in_m: f64,
    pub t_out_m: f64,
    pub cos_incidence: f64,
}

/// Ray (origin `o`, unit direction `d`) against the rectangle centred at
/// `c` with length axis at `yaw` (counter-clockwise), half sizes `hl`, `hw`.
/// Returns `None` when missed or when the origin is inside.
#[inline]
pub fn ray_box_2d(
    o: Vector2<f64>,
    d: Vector2<f64>,
    c: Vector2<f64>,
    yaw: f64,
    hl: f64,
    hw: f64,
) -> Option<Hit> {
    let (s, co) = yaw.sin_cos();
    let rel = o - c;
    let ox = co * rel.x + s * rel.y;
    let oy = -s * rel.x + co * rel.y;
    let dx = co * d.x + s * d.y;
    let dy = -s * d.x + co * d.y;
    slab2(ox, oy, dx, dy, hl, hw)
}

#[inline]
fn slab_axis(o: f64, d: f64, h: f64) -> (f64, f64) {
    if d.abs() < 1e-12 {
        if o.abs() <= h {
            (f64::NEG_INFINITY, f64::INFINITY)
        } else {
            (f64::INFINITY, f64::NEG_INFINITY)
        }
    } else {
        let inv = 1.0 / d;
        let a = (-h - o) * inv;
        let b = (h - o) * inv;
        if a < b { (a, b) } else { (b, a) }
    }
}

#[inline]
fn slab2(ox: f64, oy: f64, dx: f64, dy: f64, hl: f64, hw: f64) -> Option<Hit> {
    let (ax, bx) = slab_axis(ox, dx, hl);
    let (ay, by) = slab_axis(oy, dy, hw);
    let t_in = ax.max(ay);
    let t_out = bx.min(by);
    if t_in > t_out || t_in <= 0.0 {
        return None;
    }
    let cos_incidence = if ax > ay { dx.abs() } else { dy.abs() };
    Some(Hit {
        t_in_m: t_in,
        t_out_m: t_out,
        cos_incidence,
    })
}

/// 3D ray against an upright oriented box (footprint as in [`ray_box_2d`],
/// vertical extent `z_min..z_max`). `d` is a unit 3D direction.
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn ray_box_3d(
    o: Vector3<f64>,
    d: Vector3<f64>,
    c: Vector2<f64>,
    yaw: f64,
    hl: f64,
    hw: f64,
    z_min: f64,
    z_max: f64,
) -> Option<Hit> {
    let (s, co) = yaw.sin_cos();
    let rx = o.x - c.x;
    let ry = o.y - c.y;
    let ox = co * rx + s * ry;
    let oy = -s * rx + co * ry;
    let dx = co * d.x + s * d.y;
    let dy = -s * d.x + co * d.y;
    let (ax, bx) = slab_axis(ox, dx, hl);
    let (ay, by) = slab_axis(oy, dy, hw);
    let hz = 0.5 * (z_max - z_min);
    let (az, bz) = slab_axis(o.z - 0.5 * (z_min + z_max), d.z, hz);
    let t_in = ax.max(ay).max(az);
    let t_out = bx.min(by).min(bz);
    if t_in > t_out || t_in <= 0.0 {
        return None;
    }
    let cos_incidence = if t_in == ax {
        dx.abs()
    } else if t_in == ay {
        dy.abs()
    } else {
        d.z.abs()
    };
    Some(Hit {
        t_in_m: t_in,
        t_out_m: t_out,
        cos_incidence,
    })
}

/// Buckets object indices by the world-frame bearing range they can cover,
/// seen from one origin. A query by bearing returns every object whose
/// (padded) angular extent contains it.
#[derive(Debug, Clone)]
pub struct SectorIndex {
    buckets: Vec<Vec<u32>>,
}

impl SectorIndex {
    /// An empty index with `n` equal sectors over (−π, π].
    pub fn new(n: usize) -> Self {
        SectorIndex {
            buckets: vec![Vec::new(); n],
        }
    }

    fn bucket_of(&self, bearing: f64) -> usize {
        let n = self.buckets.len();
        let u = (bearing + std::f64::consts::PI) / std::f64::consts::TAU;
        ((u - u.floor()) * n as f64) as usize % n
    }

    /// Adds object `id` with footprint `corners` seen from `origin`, with
    /// every corner allowed to move by `pad_m` (origin and object motion).
    pub fn insert(&mut self, id: u32, origin: Vector2<f64>, corners: &[Vector2<f64>], pad_m: f64) {
        let n = self.buckets.len();
        let centre = corners.iter().fold(Vector2::zeros(), |a, c| a + c) / corners.len() as f64;
        let rel_c = centre - origin;
        let dist = corners
            .iter()
            .map(|c| (c - origin).norm())
            .fold(f64::INFINITY, f64::min);
        if dist <= pad_m + 0.5 {
            for b in &mut self.buckets {
                b.push(id);
            }
            return;
        }
        let base = rel_c.y.atan2(rel_c.x);
        let (mut lo, mut hi) = (0.0f64, 0.0f64);
        for c in corners {
            let r = c - origin;
            let a = super::traj::wrap_pi(r.y.atan2(r.x) - base);
            lo = lo.min(a);
            hi = hi.max(a);
        }
        let margin = (pad_m / dist).min(1.0).asin() + std::f64::consts::TAU / n as f64;
        lo -= margin;
        hi += margin;
        if hi - lo >= std::f64::consts::TAU {
            for b in &mut self.buckets {
                b.push(id);
            }
            return;
        }
        let first = self.bucket_of(base + lo);
        let count = (((hi - lo) / std::f64::consts::TAU) * n as f64).ceil() as usize + 1;
        for k in 0..count.min(n) {
            self.buckets[(first + k) % n].push(id);
        }
    }

    /// Sorts every bucket by `key(id)` (ascending), e.g. by distance so a
    /// ray can stop at the first object farther than its current hit.
    pub fn sort_buckets_by(&mut self, key: impl Fn(u32) -> f64) {
        for b in &mut self.buckets {
            b.sort_by(|&x, &y| key(x).total_cmp(&key(y)).then(x.cmp(&y)));
        }
    }

    /// Candidates for a ray with world bearing `bearing` (rad, CCW from east).
    #[inline]
    pub fn query(&self, bearing: f64) -> &[u32] {
        &self.buckets[self.bucket_of(bearing)]
    }
}

/// Corners of an oriented rectangle.
pub fn corners(c: Vector2<f64>, yaw: f64, l: f64, w: f64) -> [Vector2<f64>; 4] {
    let a = Vector2::new(yaw.cos(), yaw.sin()) * (l / 2.0);
    let b = Vector2::new(-yaw.sin(), yaw.cos()) * (w / 2.0);
    [c + a + b, c + a - b, c - a - b, c - a + b]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ray_hits_box_front_face() {
        let h = ray_box_2d(
            Vector2::zeros(),
            Vector2::new(1.0, 0.0),
            Vector2::new(10.0, 0.0),
            0.3,
            2.0,
            1.0,
        )
        .unwrap();
        assert!(h.t_in_m > 7.5 && h.t_in_m < 9.0 && h.t_out_m > h.t_in_m);
        assert!(
            ray_box_2d(
                Vector2::zeros(),
                Vector2::new(-1.0, 0.0),
                Vector2::new(10.0, 0.0),
                0.3,
                2.0,
                1.0
            )
            .is_none()
        );
        let h3 = ray_box_3d(
            Vector3::new(0.0, 0.0, 2.0),
            Vector3::new(1.0, 0.0, 0.0),
            Vector2::new(10.0, 0.0),
            0.0,
            2.0,
            1.0,
            0.0,
            1.5,
        );
        assert!(h3.is_none(), "ray passes above the box");
    }

    #[test]
    fn sector_index_finds_objects_across_the_wrap() {
        let mut idx = SectorIndex::new(360);
        let c = corners(Vector2::new(-20.0, 0.0), 0.0, 4.0, 2.0);
        idx.insert(7, Vector2::zeros(), &c, 0.0);
        assert!(idx.query(std::f64::consts::PI - 0.01).contains(&7));
        assert!(idx.query(-std::f64::consts::PI + 0.01).contains(&7));
        assert!(!idx.query(0.0).contains(&7));
    }
}
