//! Small fixed-size vector and rotation helpers on `[f64; 3]` (row-major 3x3 matrices), enough
//! for placing hearts and electrodes without pulling a linear-algebra type into every message.

/// A 3-vector in mm or a unit direction.
pub type Vec3 = [f64; 3];
/// A row-major 3x3 matrix: `m[row][col]`.
pub type Mat3 = [[f64; 3]; 3];

/// Smallest and largest coordinate along each axis; (+inf, -inf) for no points.
pub fn bounding_box(points: impl IntoIterator<Item = Vec3>) -> (Vec3, Vec3) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    (lo, hi)
}

pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub fn scale(a: Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

pub fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

pub fn norm(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}

/// Unit vector along `a`, or `None` when `a` is (numerically) zero or not finite.
pub fn normalise(a: Vec3) -> Option<Vec3> {
    let n = norm(a);
    (n > 1e-12 && n.is_finite()).then(|| scale(a, 1.0 / n))
}

/// `a` with its component along the unit vector `u` removed.
pub fn reject(a: Vec3, u: Vec3) -> Vec3 {
    sub(a, scale(u, dot(a, u)))
}

pub fn mat_vec(m: &Mat3, v: Vec3) -> Vec3 {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

pub fn transpose(m: &Mat3) -> Mat3 {
    std::array::from_fn(|r| std::array::from_fn(|c| m[c][r]))
}

pub fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    std::array::from_fn(|r| std::array::from_fn(|c| (0..3).map(|k| a[r][k] * b[k][c]).sum()))
}

pub fn det(m: &Mat3) -> f64 {
    dot(m[0], cross(m[1], m[2]))
}

pub fn identity() -> Mat3 {
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
}

/// Rotation by `angle_rad` about torso z (right-handed: x turns toward y).
pub fn rot_z(angle_rad: f64) -> Mat3 {
    let (s, c) = angle_rad.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// Rotation by `angle_rad` about x.
pub fn rot_x(angle_rad: f64) -> Mat3 {
    let (s, c) = angle_rad.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

/// Matrix whose columns are `x`, `y`, `z`.
pub fn from_columns(x: Vec3, y: Vec3, z: Vec3) -> Mat3 {
    [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]]
}

pub fn column(m: &Mat3, c: usize) -> Vec3 {
    [m[0][c], m[1][c], m[2][c]]
}

/// Cardiac orientation matrix of docs/science.md section 2 from the three Euler angles (degrees):
/// `R = Rz(spin) Rx'(verticality) Rl(tilt)`, which as plain matrices is the intrinsic z-x-z
/// product `Rz(a) Rx(b) Rz(g)`. Its columns are the cardiac X (right to left ventricle in the
/// short-axis plane), Y = Z x X and Z (long axis, apex to base) in torso coordinates.
pub fn euler_rotation(spin_deg: f64, verticality_deg: f64, tilt_deg: f64) -> Mat3 {
    let r = mat_mul(
        &rot_z(spin_deg.to_radians()),
        &rot_x(verticality_deg.to_radians()),
    );
    mat_mul(&r, &rot_z(tilt_deg.to_radians()))
}

/// Inverse of [`euler_rotation`] for a proper rotation with columns X, Y, Z: returns
/// (spin, verticality, tilt) in degrees with verticality in [-180, 0], the branch of the
/// paper's cohort (about -60 degrees: the apex points anteriorly and down).
pub fn euler_angles(r: &Mat3) -> (f64, f64, f64) {
    let z = column(r, 2);
    let b = -z[2].clamp(-1.0, 1.0).acos();
    let sb = b.sin();
    let a = if sb.abs() < 1e-9 {
        0.0
    } else {
        (z[0] / sb).atan2(-z[1] / sb)
    };
    let partial = mat_mul(&rot_z(a), &rot_x(b));
    let local_x = mat_vec(&transpose(&partial), column(r, 0));
    let g = local_x[1].atan2(local_x[0]);
    (a.to_degrees(), b.to_degrees(), g.to_degrees())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_round_trip_and_det() {
        for &(a, b, g) in &[
            (41.4, -63.4, -21.2),
            (10.0, -30.0, 5.0),
            (-20.0, -100.0, 170.0),
        ] {
            let r = euler_rotation(a, b, g);
            assert!((det(&r) - 1.0).abs() < 1e-12);
            let (a2, b2, g2) = euler_angles(&r);
            assert!((a - a2).abs() < 1e-9 && (b - b2).abs() < 1e-9 && (g - g2).abs() < 1e-9);
        }
        // Paper's mean orientation: apex (minus Z) anterior (-y), left (+x) and inferior (-z).
        let apex = scale(column(&euler_rotation(41.4, -63.4, -21.2), 2), -1.0);
        assert!(apex[0] > 0.0 && apex[1] < 0.0 && apex[2] < 0.0);
    }
}
