//! Belief map and trajectory file formats: round trips and refusals that name the problem.

use std::path::Path;

use diffippo_gpu::io::npy::write_npy_f32;
use diffippo_gpu::map::BeliefMap;
use diffippo_gpu::trajectory::{Pose, Trajectory, TrajectorySet};

fn err_of<T: std::fmt::Debug>(r: diffippo_gpu::Result<T>) -> String {
    r.expect_err("should be refused").to_string()
}

fn write_npy_f64(path: &Path, shape: &[u64], data: &[f64], fortran: bool) {
    use npyz::WriterBuilder;
    let f = std::fs::File::create(path).unwrap();
    let order = if fortran { npyz::Order::Fortran } else { npyz::Order::C };
    let mut w = npyz::WriteOptions::new().default_dtype().shape(shape).order(order).writer(f).begin_nd().unwrap();
    w.extend(data.iter().copied()).unwrap();
    w.finish().unwrap();
}

#[test]
fn npy_round_trip_keeps_nan_and_values() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("b.npy");
    let data: Vec<f32> = (0..12).map(|i| if i == 5 { f32::NAN } else { i as f32 / 11.0 }).collect();
    let b = BeliefMap::new(3, 4, data.clone(), &p).unwrap();
    b.save(&p).unwrap();
    let r = BeliefMap::load(&p).unwrap();
    assert_eq!((r.height, r.width), (3, 4));
    for (a, b) in r.data.iter().zip(&data) {
        assert!(a == b || (a.is_nan() && b.is_nan()));
    }
    assert_eq!(r.weights()[5], 0.0);
    assert!((r.total() - (data.iter().filter(|v| !v.is_nan()).sum::<f32>() as f64)).abs() < 1e-6);
}

#[test]
fn npy_float64_and_fortran_order() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("f.npy");
    // logical 2 x 3 matrix [[0, 1, 2], [3, 4, 5]] stored column-major
    write_npy_f64(&p, &[2, 3], &[0.0, 3.0, 1.0, 4.0, 2.0, 5.0], true);
    let r = BeliefMap::load(&p).unwrap();
    assert_eq!(r.data, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    write_npy_f64(&p, &[2, 3], &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0], false);
    assert_eq!(BeliefMap::load(&p).unwrap().data, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
}

#[test]
fn bad_npy_files_are_refused_with_the_file_name() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.npy");
    let cases: Vec<(Vec<u64>, Vec<f32>, &str)> = vec![
        (vec![2, 2], vec![0.0, f32::INFINITY, 0.0, 0.0], "infinite"),
        (vec![2, 2], vec![0.0, -0.5, 0.0, 0.0], "negative"),
        (vec![1, 1], vec![0.5], "single cell"),
        (vec![0, 4], vec![], "empty"),
        (vec![2, 2, 2], vec![0.0; 8], "2-D"),
    ];
    for (shape, data, want) in cases {
        write_npy_f32(&p, &shape, &data).unwrap();
        let e = err_of(BeliefMap::load(&p));
        assert!(e.contains("bad.npy") && e.contains(want), "{e} (wanted {want})");
    }
    std::fs::write(&p, b"not numpy").unwrap();
    assert!(err_of(BeliefMap::load(&p)).contains("bad.npy"));
    let missing = dir.path().join("missing.npy");
    assert!(err_of(BeliefMap::load(&missing)).contains("missing.npy"));
    let e = err_of(BeliefMap::load(&dir.path().join("b.tiff")));
    assert!(e.contains(".npy or .png"), "{e}");
}

#[test]
fn png_gray_8_and_16_bit_and_rgb_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p8 = dir.path().join("g8.png");
    image::GrayImage::from_raw(3, 2, vec![0, 51, 102, 153, 204, 255]).unwrap().save(&p8).unwrap();
    let b = BeliefMap::load(&p8).unwrap();
    assert_eq!((b.height, b.width), (2, 3));
    assert!((b.data[1] - 0.2).abs() < 1e-6 && b.data[5] == 1.0);
    let p16 = dir.path().join("g16.png");
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(2, 1, vec![0u16, 65535]).unwrap().save(&p16).unwrap();
    assert_eq!(BeliefMap::load(&p16).unwrap().data, vec![0.0, 1.0]);
    let prgb = dir.path().join("rgb.png");
    image::RgbImage::new(4, 4).save(&prgb).unwrap();
    let e = err_of(BeliefMap::load(&prgb));
    assert!(e.contains("rgb.png") && e.contains("grayscale") && e.contains("Rgb8"), "{e}");
    // write and read back through our own PNG writer
    let out = dir.path().join("out.png");
    b.save(&out).unwrap();
    assert_eq!(BeliefMap::load(&out).unwrap().data, b.data);
}

#[test]
fn trajectories_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("t.csv");
    let set = TrajectorySet::new(vec![
        Trajectory { id: 0, poses: vec![Pose::new(1.5, 2.0, 0.25), Pose::new(3.0, 4.0, -1.0)] },
        Trajectory { id: 7, poses: vec![Pose::new(10.0, 11.0, 3.0)] },
    ]);
    set.write_csv(&p).unwrap();
    assert_eq!(TrajectorySet::read_csv(&p).unwrap(), set);
    assert!((set.trajectories[0].path_length() - 2.5).abs() < 1e-12);
}

#[test]
fn trajectory_rows_in_any_order_and_extra_columns() {
    let text = "theta,y,x,t,traj,note\n0,1,1,1,2,a\n0,0,0,0,2,b\n0,5,5,0,1,c\n";
    let s = TrajectorySet::parse_csv(text.as_bytes(), Path::new("t.csv")).unwrap();
    assert_eq!(s.trajectories.iter().map(|t| t.id).collect::<Vec<_>>(), vec![1, 2]);
    assert_eq!(s.trajectories[1].poses[0], Pose::new(0.0, 0.0, 0.0));
}

#[test]
fn bad_trajectory_files_name_the_line() {
    let cases = [
        ("traj,t,x,y\n0,0,1,1\n", "missing column `theta`"),
        ("traj,t,x,y,theta\n0,0,1,nan,0\n", "line 2: `y` = nan is not finite"),
        ("traj,t,x,y,theta\n0,0,1,2,0\n0,1,inf,2,0\n", "line 3: `x` = inf is not finite"),
        ("traj,t,x,y,theta\n0,0,1,2,0\n0,2,1,2,0\n", "line 3: trajectory 0 jumps to t = 2; t = 1 is missing"),
        ("traj,t,x,y,theta\n0,0,1,2,0\n0,0,1,2,0\n", "repeats t = 0"),
        ("traj,t,x,y,theta\n0,1,1,2,0\n", "t = 0 is missing"),
        ("traj,t,x,y,theta\n0,0.5,1,2,0\n", "line 2: `t` = \"0.5\" is not a non-negative integer"),
        ("traj,t,x,y,theta\n0,0,abc,2,0\n", "line 2: `x` = \"abc\" is not a number"),
        ("traj,t,x,y,theta\n", "no trajectory rows"),
        ("traj,t,x,y,theta\n0,0,1\n", "line 2"),
    ];
    for (text, want) in cases {
        let e = err_of(TrajectorySet::parse_csv(text.as_bytes(), Path::new("plan.csv")));
        assert!(e.contains("plan.csv") && e.contains(want), "{e:?} should contain {want:?}");
    }
}
