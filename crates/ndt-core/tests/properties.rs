//! Property tests of the Gaussian maths of ndt-core against brute force and nalgebra.

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Point3, Rotation3, SymmetricEigen, Vector3};
use ndt_core::{
    Cloud, GaussianCell, MomentAccumulator, NdtCell, Regularisation, cholesky_inverse,
    kl_divergence, symmetric_eigenvalues, symmetric_kl, voxel_ndt,
};
use proptest::prelude::*;

/// Textbook covariance: `1/(n-1) sum (x - mu)(x - mu)^T` with the mean from a plain sum.
fn brute_force(points: &[Point3<f64>]) -> (Vector3<f64>, Matrix3<f64>) {
    let n = points.len() as f64;
    let mean = points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let mut c = Matrix3::zeros();
    for p in points {
        let d = p.coords - mean;
        c += d * d.transpose();
    }
    (mean, c / (n - 1.0))
}

fn close(a: &Matrix3<f64>, b: &Matrix3<f64>, tol: f64) -> bool {
    (a - b).abs().max() <= tol * (1.0 + b.abs().max())
}

fn nalgebra_eigenvalues(c: &Matrix3<f64>) -> [f64; 3] {
    let mut e: Vec<f64> = SymmetricEigen::new(*c)
        .eigenvalues
        .iter()
        .copied()
        .collect();
    e.sort_by(|a, b| b.total_cmp(a));
    [e[0], e[1], e[2]]
}

prop_compose! {
    /// 5..60 points of an anisotropic blob somewhere (offset up to 1e4, so precision matters).
    fn blob()(
        offset in prop::array::uniform3(-1e4f64..1e4),
        scale in prop::array::uniform3(0.01f64..3.0),
        raw in prop::collection::vec(prop::array::uniform3(-1.0f64..1.0), 5..60),
    ) -> Vec<Point3<f64>> {
        raw.iter()
            .map(|r| Point3::new(
                offset[0] + scale[0] * r[0],
                offset[1] + scale[1] * (r[1] + 0.3 * r[0]),
                offset[2] + scale[2] * r[2],
            ))
            .collect()
    }
}

prop_compose! {
    fn rotation()(axis in prop::array::uniform3(-1.0f64..1.0), angle in -3.1f64..3.1)
        -> Rotation3<f64> {
        let v = Vector3::from(axis);
        if v.norm() < 1e-3 { Rotation3::identity() } else {
            Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(v), angle)
        }
    }
}

proptest! {
    #[test]
    fn cell_equals_brute_force(points in blob()) {
        let cell = NdtCell::from_points(&points).unwrap();
        let (mean, cov) = brute_force(&points);
        prop_assert_eq!(cell.n_points as usize, points.len());
        prop_assert!((cell.mean - mean).norm() <= 1e-9 * (1.0 + mean.norm()));
        prop_assert!(close(&cell.cov, &cov, 1e-8), "{} vs {}", cell.cov, cov);
    }

    #[test]
    fn shifted_accumulator_equals_brute_force(points in blob(), k in 0usize..5) {
        // Any point of the cell as the shift origin (the sampler uses the seed).
        let mut acc = MomentAccumulator::new(points[k].coords);
        for p in &points {
            acc.push(p);
        }
        let cell = acc.cell().unwrap();
        let (mean, cov) = brute_force(&points);
        prop_assert!((cell.mean - mean).norm() <= 1e-9 * (1.0 + mean.norm()));
        prop_assert!(close(&cell.cov, &cov, 1e-8));
    }

    #[test]
    fn kl_is_zero_on_self_nonnegative_and_symmetric(a in blob(), b in blob()) {
        let reg = Regularisation::default();
        let p = GaussianCell::new(&NdtCell::from_points(&a).unwrap(), &reg).unwrap();
        let q = GaussianCell::new(&NdtCell::from_points(&b).unwrap(), &reg).unwrap();
        prop_assert!(symmetric_kl(&p, &p).abs() <= 1e-9);
        prop_assert!(kl_divergence(&p, &p).abs() <= 1e-9);
        let pq = kl_divergence(&p, &q);
        let qp = kl_divergence(&q, &p);
        prop_assert!(pq >= -1e-9 && qp >= -1e-9);
        let s = symmetric_kl(&p, &q);
        prop_assert!(s >= 0.0);
        prop_assert!((s - symmetric_kl(&q, &p)).abs() <= 1e-9 * (1.0 + s));
        // The closed form without log-determinants equals the definition.
        prop_assert!((s - 0.5 * (pq + qp)).abs() <= 1e-7 * (1.0 + s), "{} vs {}", s, 0.5 * (pq + qp));
    }

    #[test]
    fn rotation_preserves_eigenvalues(points in blob(), r in rotation()) {
        let cell = NdtCell::from_points(&points).unwrap();
        let moved = cell.rigid_transform(r.matrix(), &Vector3::new(1.0, -2.0, 3.0));
        let row = cell.transform_row_vector(r.matrix());
        let e0 = nalgebra_eigenvalues(&cell.cov);
        for c in [moved.cov, row.cov] {
            let e = nalgebra_eigenvalues(&c);
            for i in 0..3 {
                prop_assert!((e[i] - e0[i]).abs() <= 1e-9 * (1.0 + e0[0]));
            }
        }
    }

    #[test]
    fn cells_of_a_moved_cloud_are_the_moved_cells(points in blob(), r in rotation(),
                                                  t in prop::array::uniform3(-50.0f64..50.0)) {
        let t = Vector3::from(t);
        let moved: Vec<Point3<f64>> = points.iter().map(|p| r * p + t).collect();
        let direct = NdtCell::from_points(&moved).unwrap();
        let propagated = NdtCell::from_points(&points).unwrap().rigid_transform(r.matrix(), &t);
        prop_assert_eq!(direct.n_points, propagated.n_points);
        prop_assert!((direct.mean - propagated.mean).norm() <= 1e-8 * (1.0 + direct.mean.norm()));
        prop_assert!(close(&direct.cov, &propagated.cov, 1e-8));
    }

    #[test]
    fn row_vector_propagation_matches_transformed_points(points in blob(),
            m in prop::array::uniform9(-2.0f64..2.0)) {
        // Official convention: a point is a row x, transformed as x T (= T^T x as a column).
        let t = Matrix3::from_row_slice(&m);
        let moved: Vec<Point3<f64>> = points.iter()
            .map(|p| Point3::from((p.coords.transpose() * t).transpose()))
            .collect();
        let direct = NdtCell::from_points(&moved).unwrap();
        let propagated = NdtCell::from_points(&points).unwrap().transform_row_vector(&t);
        prop_assert!((direct.mean - propagated.mean).norm() <= 1e-8 * (1.0 + direct.mean.norm()));
        prop_assert!(close(&direct.cov, &propagated.cov, 1e-7));
    }

    #[test]
    fn closed_form_eigenvalues_match_nalgebra(points in blob()) {
        let c = NdtCell::from_points(&points).unwrap().cov;
        let e = symmetric_eigenvalues(&c);
        let n = nalgebra_eigenvalues(&c);
        for i in 0..3 {
            prop_assert!((e[i] - n[i]).abs() <= 1e-10 * (1.0 + n[0]), "{:?} vs {:?}", e, n);
        }
    }

    #[test]
    fn regularisation_floors_eigenvalues_and_keeps_eigenvectors(points in blob(),
            flat in 0usize..3, ratio in 1e-4f64..0.3) {
        // Squash one axis to make planar / linear cells.
        let pts: Vec<Point3<f64>> = points.iter().map(|p| {
            let mut q = *p;
            if flat >= 1 { q.z = points[0].z + 1e-9 * (q.z - points[0].z); }
            if flat == 2 { q.y = points[0].y + 1e-9 * (q.y - points[0].y); }
            q
        }).collect();
        let c = NdtCell::from_points(&pts).unwrap().cov;
        let reg = Regularisation { ratio, min_eigenvalue: 1e-12 };
        let out = reg.apply(&c);
        let eig = SymmetricEigen::new(c);
        let lmax = eig.eigenvalues.max();
        let floor = (ratio * lmax).max(1e-12);
        // Expected: same eigenvectors, eigenvalues clamped at the floor.
        let clamped = eig.eigenvalues.map(|l| l.max(floor));
        let expected = eig.eigenvectors * Matrix3::from_diagonal(&clamped) * eig.eigenvectors.transpose();
        prop_assert!((out - expected).abs().max() <= 1e-9 * lmax.max(1e-12),
            "{} vs {}", out, expected);
        prop_assert!(cholesky_inverse(&out).is_some());
    }
}

#[test]
fn cholesky_inverse_is_the_inverse() {
    let a = Matrix3::new(4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0);
    let (inv, log_det) = cholesky_inverse(&a).unwrap();
    assert!((a * inv - Matrix3::identity()).abs().max() < 1e-14);
    assert!((log_det - a.determinant().ln()).abs() < 1e-14);
    assert!(cholesky_inverse(&Matrix3::new(1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0)).is_none());
}

#[test]
fn identical_points_give_zero_covariance_and_an_isotropic_floor() {
    let pts = vec![Point3::new(3.0, -1.0, 2.0); 8];
    let cell = NdtCell::from_points(&pts).unwrap();
    assert_eq!(cell.cov, Matrix3::zeros());
    let reg = Regularisation::default();
    assert_eq!(
        reg.apply(&cell.cov),
        Matrix3::identity() * reg.min_eigenvalue
    );
    let g = GaussianCell::new(&cell, &reg).unwrap();
    assert_eq!(symmetric_kl(&g, &g), 0.0);
    // With no absolute floor there is no Gaussian: an error, not a NaN.
    assert!(
        GaussianCell::new(
            &cell,
            &Regularisation {
                ratio: 1e-3,
                min_eigenvalue: 0.0
            }
        )
        .is_err()
    );
}

#[test]
fn too_few_points_is_an_error() {
    assert!(NdtCell::from_points(&[]).is_err());
    assert!(NdtCell::from_points(&[Point3::origin()]).is_err());
}

#[test]
fn row12_round_trip() {
    let pts: Vec<_> = (0..9)
        .map(|i| Point3::new(i as f64, (i * i) as f64 * 0.1, 1.0 - i as f64))
        .collect();
    let cell = NdtCell::from_points(&pts).unwrap();
    assert_eq!(NdtCell::from_row12(&cell.to_row12(), cell.n_points), cell);
}

#[test]
fn voxel_ndt_equals_brute_force_grouping() {
    // Deterministic pseudo-random cloud.
    let mut state = 0x1234_5678_u64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let pts: Vec<Point3<f64>> = (0..3000)
        .map(|_| Point3::new(4.0 * next() - 2.0, 3.0 * next(), 0.5 * next()))
        .collect();
    let cloud = Cloud::new(pts.clone()).unwrap();
    let size = 0.5;
    let cells = voxel_ndt(&cloud, size, 5).unwrap();
    let mut groups: BTreeMap<[i64; 3], Vec<Point3<f64>>> = BTreeMap::new();
    for p in &pts {
        let k = [
            (p.x / size).floor() as i64,
            (p.y / size).floor() as i64,
            (p.z / size).floor() as i64,
        ];
        groups.entry(k).or_default().push(*p);
    }
    let expected: Vec<(Vector3<f64>, Matrix3<f64>, usize)> = groups
        .values()
        .filter(|g| g.len() >= 5)
        .map(|g| {
            let (m, c) = brute_force(g);
            (m, c, g.len())
        })
        .collect();
    assert_eq!(cells.len(), expected.len());
    for (cell, (m, c, n)) in cells.iter().zip(&expected) {
        assert_eq!(cell.n_points as usize, *n);
        assert!((cell.mean - m).norm() < 1e-12);
        assert!(close(&cell.cov, c, 1e-10));
    }
    assert!(voxel_ndt(&cloud, 0.0, 5).is_err());
    assert!(voxel_ndt(&cloud, f64::NAN, 5).is_err());
    assert!(voxel_ndt(&Cloud::default(), 1.0, 5).unwrap().is_empty());
}
