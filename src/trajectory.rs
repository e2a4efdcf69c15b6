//! Trajectories: K sequences of planar poses (x, y, theta) in the grid frame. Their CSV
//! form `traj,t,x,y,theta` is read and written in [`crate::io::trajectory`].

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

impl Pose {
    pub fn new(x: f64, y: f64, theta: f64) -> Self {
        Pose { x, y, theta }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// The `traj` column value.
    pub id: u32,
    pub poses: Vec<Pose>,
}

impl Trajectory {
    /// Sum of Euclidean segment lengths, in pixels.
    pub fn path_length(&self) -> f64 {
        path_length(&self.poses)
    }
}

/// Sum of Euclidean segment lengths of a pose sequence, in pixels.
pub fn path_length(poses: &[Pose]) -> f64 {
    poses.windows(2).map(|w| (w[1].x - w[0].x).hypot(w[1].y - w[0].y)).sum()
}

/// Trajectories in ascending id order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TrajectorySet {
    pub trajectories: Vec<Trajectory>,
}

impl TrajectorySet {
    pub fn new(trajectories: Vec<Trajectory>) -> Self {
        TrajectorySet { trajectories }
    }

    pub fn len(&self) -> usize {
        self.trajectories.len()
    }

    pub fn is_empty(&self) -> bool {
        self.trajectories.is_empty()
    }

    pub fn total_poses(&self) -> usize {
        self.trajectories.iter().map(|t| t.poses.len()).sum()
    }
}
