//! The optional 32-beam spinning lidar: a KITTI-odometry-style sequence (float32 `xyzi` scans,
//! `poses.txt` 3x4 row-major per line, `times.txt`) and benchmark submaps from its scans.

use ndt_synth::{LidarKind, SynthConfig};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn tempdir() -> tempfile::TempDir {
    ndt_testkit::scratch::ram_tempdir().expect("temporary directory")
}

#[test]
fn velodyne_writes_a_kitti_sequence_and_submaps() -> Result<()> {
    let mut cfg = SynthConfig::tiny(5);
    cfg.route.nodes = vec![[7, 4], [7, 5]];
    cfg.runs.n_runs = 1;
    cfg.sensor.lidar = LidarKind::Velodyne32;
    cfg.sensor.velodyne_azimuths = 256;
    let dir = tempdir();
    let summary = ndt_synth::generate(&cfg, dir.path(), &|_| {})?;
    let run = &summary.runs[0];
    let seq = dir.path().join("kitti/sequences/00");
    let poses = std::fs::read_to_string(seq.join("poses.txt"))?;
    let poses: Vec<Vec<f64>> = poses
        .lines()
        .map(|l| {
            l.split(' ')
                .map(str::parse)
                .collect::<std::result::Result<Vec<f64>, _>>()
        })
        .collect::<std::result::Result<_, _>>()?;
    assert_eq!(poses.len(), run.scans);
    assert!(poses.iter().all(|p| p.len() == 12));
    let identity = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    assert!(
        poses[0]
            .iter()
            .zip(identity)
            .all(|(a, b)| (a - b).abs() < 1e-9)
    );
    // The sensor is x-forward: the last pose is far ahead along x (the route is ~150 m straight).
    let last = &poses[poses.len() - 1];
    assert!(
        last[3] > 100.0 && last[7].abs() < 10.0 && last[11].abs() < 1.0,
        "{last:?}"
    );
    let times = std::fs::read_to_string(seq.join("times.txt"))?;
    assert_eq!(times.lines().count(), run.scans);
    for k in (0..run.scans).step_by(37) {
        let b = std::fs::read(seq.join("velodyne").join(format!("{k:06}.bin")))?;
        assert_eq!(b.len() % 16, 0);
        let n = b.len() / 16;
        assert!(n > 1000 && n <= 32 * 256, "{n} points");
        let xyzi: Vec<f32> = b
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        assert!(
            xyzi.chunks_exact(4)
                .all(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() <= 50.0
                    && (0.0..=1.0).contains(&p[3]))
        );
        // Ground returns lie about 2.4 m below the roof-mounted sensor.
        assert!(xyzi.chunks_exact(4).any(|p| (p[2] + 2.45).abs() < 0.2));
    }
    assert!(
        run.train_submaps >= 5,
        "{} training submaps",
        run.train_submaps
    );
    Ok(())
}
