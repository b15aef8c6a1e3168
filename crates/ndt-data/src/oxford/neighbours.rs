//! Exact fixed-radius search on 2-D (northing, easting) positions with a uniform grid.
//!
//! Membership is `dn^2 + de^2 <= r^2`, as sklearn's `KDTree.query_radius` (which compares squared
//! distances with `<=`), the search every official set script uses.

use std::collections::HashMap;

/// A grid over 2-D positions with square buckets of the query radius.
pub(crate) struct RadiusIndex {
    cell_m: f64,
    positions: Vec<[f64; 2]>,
    buckets: HashMap<(i64, i64), Vec<usize>>,
}

impl RadiusIndex {
    /// Indexes `positions` (`[northing, easting]`) for queries of radius up to `cell_m`.
    pub(crate) fn new(positions: Vec<[f64; 2]>, cell_m: f64) -> Self {
        let mut buckets: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
        for (i, p) in positions.iter().enumerate() {
            buckets.entry(Self::key(p, cell_m)).or_default().push(i);
        }
        Self {
            cell_m,
            positions,
            buckets,
        }
    }

    fn key(p: &[f64; 2], cell_m: f64) -> (i64, i64) {
        (
            (p[0] / cell_m).floor() as i64,
            (p[1] / cell_m).floor() as i64,
        )
    }

    /// Indices of the positions within `radius_m` (boundary included) of `q`, ascending.
    /// `radius_m` must not exceed the cell size.
    pub(crate) fn within(&self, q: [f64; 2], radius_m: f64) -> Vec<usize> {
        debug_assert!(radius_m <= self.cell_m);
        let (kx, ky) = Self::key(&q, self.cell_m);
        let r2 = radius_m * radius_m;
        let mut out = Vec::new();
        for dx in -1..=1 {
            for dy in -1..=1 {
                if let Some(bucket) = self.buckets.get(&(kx + dx, ky + dy)) {
                    for &i in bucket {
                        let p = self.positions[i];
                        let (dn, de) = (p[0] - q[0], p[1] - q[1]);
                        if dn * dn + de * de <= r2 {
                            out.push(i);
                        }
                    }
                }
            }
        }
        out.sort_unstable();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn grid_equals_brute_force(
            pts in proptest::collection::vec((-200.0f64..200.0, -200.0f64..200.0), 1..60),
            q in (-200.0f64..200.0, -200.0f64..200.0),
            r in 1.0f64..50.0,
        ) {
            let positions: Vec<[f64; 2]> =
                pts.iter().map(|&(a, b)| [5_735_000.0 + a, 620_000.0 + b]).collect();
            let q = [5_735_000.0 + q.0, 620_000.0 + q.1];
            let index = RadiusIndex::new(positions.clone(), 50.0);
            let brute: Vec<usize> = (0..positions.len())
                .filter(|&i| {
                    let (dn, de) = (positions[i][0] - q[0], positions[i][1] - q[1]);
                    dn * dn + de * de <= r * r
                })
                .collect();
            prop_assert_eq!(index.within(q, r), brute);
        }
    }

    #[test]
    fn boundary_is_included() {
        let index = RadiusIndex::new(vec![[0.0, 0.0], [10.0, 0.0], [0.0, 10.000_001]], 10.0);
        assert_eq!(index.within([0.0, 0.0], 10.0), vec![0, 1]);
    }
}
