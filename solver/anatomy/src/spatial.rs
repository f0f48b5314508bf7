//! A uniform bucket grid over a point set: nearest-point and radius queries for the importers.

use crate::math::{self, Vec3};

#[derive(Debug)]
pub(crate) struct PointGrid<'a> {
    points: &'a [Vec3],
    lo: Vec3,
    cell: f64,
    dims: [usize; 3],
    /// Bucket start offsets into `order` (CSR layout), length = buckets + 1.
    start: Vec<u32>,
    order: Vec<u32>,
}

impl<'a> PointGrid<'a> {
    /// `cell` is the bucket edge in the points' units; points must be finite.
    pub(crate) fn new(points: &'a [Vec3], cell: f64) -> Self {
        let (mut lo, mut hi) = crate::math::bounding_box(points.iter().copied());
        if points.is_empty() {
            lo = [0.0; 3];
            hi = [0.0; 3];
        }
        let dims: [usize; 3] =
            std::array::from_fn(|a| (((hi[a] - lo[a]) / cell).floor() as usize + 1).min(4096));
        let n_buckets = dims[0] * dims[1] * dims[2];
        let mut count = vec![0u32; n_buckets + 1];
        let keys: Vec<usize> = points
            .iter()
            .map(|&p| {
                let b = Self::bucket_of(lo, cell, dims, p);
                b[0] + dims[0] * (b[1] + dims[1] * b[2])
            })
            .collect();
        for &k in &keys {
            count[k + 1] += 1;
        }
        for i in 0..n_buckets {
            count[i + 1] += count[i];
        }
        let mut fill = count.clone();
        let mut order = vec![0u32; points.len()];
        for (i, &k) in keys.iter().enumerate() {
            order[fill[k] as usize] = i as u32;
            fill[k] += 1;
        }
        Self {
            points,
            lo,
            cell,
            dims,
            start: count,
            order,
        }
    }

    fn bucket_of(lo: Vec3, cell: f64, dims: [usize; 3], p: Vec3) -> [usize; 3] {
        std::array::from_fn(|a| {
            let v = ((p[a] - lo[a]) / cell).floor();
            if v < 0.0 {
                0
            } else {
                (v as usize).min(dims[a] - 1)
            }
        })
    }

    /// Visits every point in buckets within `radius` of `p` (a superset of the ball).
    fn visit(&self, p: Vec3, radius: f64, mut f: impl FnMut(usize)) {
        let lo: [i64; 3] =
            std::array::from_fn(|a| ((p[a] - radius - self.lo[a]) / self.cell).floor() as i64);
        let hi: [i64; 3] =
            std::array::from_fn(|a| ((p[a] + radius - self.lo[a]) / self.cell).floor() as i64);
        let clamp = |v: i64, a: usize| v.clamp(0, self.dims[a] as i64 - 1) as usize;
        if (0..3).any(|a| hi[a] < 0 || lo[a] >= self.dims[a] as i64) {
            return;
        }
        for k in clamp(lo[2], 2)..=clamp(hi[2], 2) {
            for j in clamp(lo[1], 1)..=clamp(hi[1], 1) {
                for i in clamp(lo[0], 0)..=clamp(hi[0], 0) {
                    let b = i + self.dims[0] * (j + self.dims[1] * k);
                    for &q in &self.order[self.start[b] as usize..self.start[b + 1] as usize] {
                        f(q as usize);
                    }
                }
            }
        }
    }

    /// Nearest point within `max_dist`: (index, distance). Searches rings of buckets of
    /// growing Chebyshev radius k around p's bucket; after ring k every unvisited point is at
    /// least k bucket edges away, so the search stops as soon as the best hit is that close.
    pub(crate) fn nearest(&self, p: Vec3, max_dist: f64) -> Option<(usize, f64)> {
        let c: [i64; 3] = std::array::from_fn(|a| ((p[a] - self.lo[a]) / self.cell).floor() as i64);
        let dims: [i64; 3] = std::array::from_fn(|a| self.dims[a] as i64);
        let max_ring = (max_dist / self.cell).ceil() as i64 + 1;
        let mut best: Option<(usize, f64)> = None;
        let scan = |b: [i64; 3], best: &mut Option<(usize, f64)>| {
            if (0..3).any(|a| b[a] < 0 || b[a] >= dims[a]) {
                return;
            }
            let k = (b[0] + dims[0] * (b[1] + dims[1] * b[2])) as usize;
            for &q in &self.order[self.start[k] as usize..self.start[k + 1] as usize] {
                let d = math::sub(self.points[q as usize], p);
                let d2 = math::dot(d, d);
                if best.is_none_or(|(_, b)| d2 < b) {
                    *best = Some((q as usize, d2));
                }
            }
        };
        for k in 0..=max_ring {
            for bz in c[2] - k..=c[2] + k {
                if bz < 0 || bz >= dims[2] {
                    continue;
                }
                for by in c[1] - k..=c[1] + k {
                    if by < 0 || by >= dims[1] {
                        continue;
                    }
                    if (bz - c[2]).abs() < k && (by - c[1]).abs() < k {
                        scan([c[0] - k, by, bz], &mut best);
                        if k > 0 {
                            scan([c[0] + k, by, bz], &mut best);
                        }
                    } else {
                        for bx in (c[0] - k).max(0)..=(c[0] + k).min(dims[0] - 1) {
                            scan([bx, by, bz], &mut best);
                        }
                    }
                }
            }
            if let Some((_, d2)) = best
                && d2.sqrt() <= k as f64 * self.cell
            {
                break;
            }
            if k as f64 * self.cell > max_dist {
                break;
            }
        }
        best.map(|(q, d2)| (q, d2.sqrt()))
            .filter(|&(_, d)| d <= max_dist)
    }

    /// Indices of all points within `radius` of `p`.
    pub(crate) fn within(&self, p: Vec3, radius: f64, out: &mut Vec<usize>) {
        out.clear();
        let r2 = radius * radius;
        self.visit(p, radius, |q| {
            let d = math::sub(self.points[q], p);
            if math::dot(d, d) <= r2 {
                out.push(q);
            }
        });
    }
}
