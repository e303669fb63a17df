//! UR5 kinematics (standard DH parameters published by Universal Robots) and the pose
//! conversions both the emulator and the driver need: rotation vectors (the UR pose
//! convention `[x, y, z, rx, ry, rz]`) and roll/pitch/yaw.

use nalgebra::{Matrix3, Matrix6, Rotation3, Vector3, Vector6};

/// UR5 DH `d` (m).
const D: [f64; 6] = [0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823];
/// UR5 DH `a` (m).
const A: [f64; 6] = [0.0, -0.425, -0.39225, 0.0, 0.0, 0.0];
/// UR5 DH `alpha` (rad).
const ALPHA: [f64; 6] = [
    std::f64::consts::FRAC_PI_2,
    0.0,
    0.0,
    std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    0.0,
];

/// A home configuration with the tool pointing straight down.
pub const HOME_Q: [f64; 6] = [
    0.0,
    -std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    0.0,
];

/// Forward kinematics: flange position and orientation in the base frame.
pub fn forward(q: &[f64; 6]) -> (Vector3<f64>, Rotation3<f64>) {
    let mut r = Matrix3::identity();
    let mut p = Vector3::zeros();
    for i in 0..6 {
        let (st, ct) = q[i].sin_cos();
        let (sa, ca) = ALPHA[i].sin_cos();
        let ri = Matrix3::new(ct, -st * ca, st * sa, st, ct * ca, -ct * sa, 0.0, sa, ca);
        let pi = Vector3::new(A[i] * ct, A[i] * st, D[i]);
        p += r * pi;
        r *= ri;
    }
    (p, Rotation3::from_matrix_unchecked(r))
}

/// Geometric Jacobian by central differences (6×6: linear then angular rows).
pub fn jacobian(q: &[f64; 6]) -> Matrix6<f64> {
    const H: f64 = 1e-6;
    let mut j = Matrix6::zeros();
    for k in 0..6 {
        let mut qp = *q;
        let mut qm = *q;
        qp[k] += H;
        qm[k] -= H;
        let (pp, rp) = forward(&qp);
        let (pm, rm) = forward(&qm);
        let dp = (pp - pm) / (2.0 * H);
        let dr = small_rotation_vector(&(rp * rm.inverse())) / (2.0 * H);
        for row in 0..3 {
            j[(row, k)] = dp[row];
            j[(row + 3, k)] = dr[row];
        }
    }
    j
}

/// Joint velocities realising a Cartesian twist `[v; ω]` (damped least squares, so a
/// near-singular pose slows down instead of blowing up).
pub fn joint_velocity(q: &[f64; 6], twist: &Vector6<f64>) -> Vector6<f64> {
    const LAMBDA2: f64 = 1e-4;
    let j = jacobian(q);
    let jjt = j * j.transpose() + Matrix6::identity() * LAMBDA2;
    match jjt.try_inverse() {
        Some(inv) => j.transpose() * inv * twist,
        None => Vector6::zeros(),
    }
}

/// Numerical inverse kinematics from `seed` to a target pose; returns the joint angles
/// and the remaining position error (m).
pub fn solve_ik(
    seed: &[f64; 6],
    target_p: &Vector3<f64>,
    target_r: &Rotation3<f64>,
) -> ([f64; 6], f64) {
    let mut q = *seed;
    for _ in 0..500 {
        let (p, r) = forward(&q);
        let ep = target_p - p;
        let er = rotation_vector(&(target_r * r.inverse()));
        if ep.norm() < 1e-9 && er.norm() < 1e-9 {
            break;
        }
        let twist = Vector6::new(ep.x, ep.y, ep.z, er.x, er.y, er.z);
        let dq = joint_velocity(&q, &twist);
        for k in 0..6 {
            q[k] += dq[k];
        }
    }
    let (p, _) = forward(&q);
    (q, (target_p - p).norm())
}

/// A rotation from a UR rotation vector (axis × angle).
pub fn rotation_from_rotvec(rv: [f64; 3]) -> Rotation3<f64> {
    Rotation3::new(Vector3::new(rv[0], rv[1], rv[2]))
}

/// The UR rotation vector of a rotation.
pub fn rotvec(r: &Rotation3<f64>) -> [f64; 3] {
    let v = rotation_vector(r);
    [v.x, v.y, v.z]
}

/// Axis × angle of a rotation, through the quaternion with `atan2`, so it stays finite at
/// angles near 0 and π where `acos` of a rounded trace would give NaN.
pub fn rotation_vector(r: &Rotation3<f64>) -> Vector3<f64> {
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(r);
    let (w, v) = (q.w, q.imag());
    let s = v.norm();
    if s < 1e-15 {
        return v * 2.0;
    }
    let (w, v) = if w < 0.0 { (-w, -v) } else { (w, v) };
    v * (2.0 * s.atan2(w) / s)
}

/// `sin θ · axis` from the skew part of `r`: exact to first order for the small rotations
/// of velocity control and finite differences, and never NaN.
pub fn small_rotation_vector(r: &Rotation3<f64>) -> Vector3<f64> {
    let m = r.matrix();
    Vector3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    ) * 0.5
}

/// Roll, pitch, yaw (X-Y-Z fixed axes, `R = Rz(yaw) Ry(pitch) Rx(roll)`).
pub fn roll_pitch_yaw(r: &Rotation3<f64>) -> [f64; 3] {
    let (roll, pitch, yaw) = r.euler_angles();
    [roll, pitch, yaw]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn home_points_tool_down() {
        let (p, r) = forward(&HOME_Q);
        let tool_z = r * Vector3::z();
        assert!(
            (tool_z.z + 1.0).abs() < 1e-9,
            "tool z axis {tool_z:?} at {p:?}"
        );
    }

    #[test]
    fn zero_configuration_matches_published_geometry() {
        // All joints at zero: the arm lies stretched along -x (a2 + a3), offset by
        // d4 + d6 in -y, at height d1 - d5.
        let (p, _) = forward(&[0.0; 6]);
        assert!(
            (p - Vector3::new(-0.81725, -0.19145, -0.005491)).norm() < 1e-6,
            "{p:?}"
        );
    }

    #[test]
    fn resolved_rate_follows_a_cartesian_velocity() {
        let q0 = HOME_Q;
        let (p0, r0) = forward(&q0);
        let twist = Vector6::new(0.01, -0.02, 0.005, 0.0, 0.0, 0.0);
        let mut q = q0;
        let dt = 0.008;
        for _ in 0..125 {
            let dq = joint_velocity(&q, &twist);
            for k in 0..6 {
                q[k] += dq[k] * dt;
            }
        }
        let (p1, r1) = forward(&q);
        let moved = p1 - p0;
        assert!(
            (moved - Vector3::new(0.01, -0.02, 0.005)).norm() < 1e-4,
            "{moved:?}"
        );
        assert!((r1 * r0.inverse()).angle() < 1e-3);
    }

    #[test]
    fn ik_reaches_a_target() {
        let (p0, r0) = forward(&HOME_Q);
        let target = p0 + Vector3::new(-0.3, 0.1, -0.2);
        let (q, err) = solve_ik(&HOME_Q, &target, &r0);
        assert!(err < 1e-6, "error {err}");
        let (p, _) = forward(&q);
        assert!((p - target).norm() < 1e-6);
    }

    #[test]
    fn rotation_vectors_stay_finite_at_zero_and_pi() {
        let id = Rotation3::identity();
        assert_eq!(rotation_vector(&id), Vector3::zeros());
        let down = Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let rv = rotation_vector(&down);
        assert!((rv.norm() - std::f64::consts::PI).abs() < 1e-9, "{rv:?}");
        // Products of nearly equal rotations: rounding must not produce NaN.
        let (_, r) = forward(&HOME_Q);
        let d = r * r.inverse();
        assert!(rotation_vector(&d).iter().all(|x| x.is_finite()));
        assert!(small_rotation_vector(&d).iter().all(|x| x.is_finite()));
    }

    #[test]
    fn rotvec_and_rpy_round_trip() {
        let r = Rotation3::from_euler_angles(0.1, -0.2, 0.3);
        let back = rotation_from_rotvec(rotvec(&r));
        assert!((back.inverse() * r).angle() < 1e-12);
        let rpy = roll_pitch_yaw(&r);
        assert!(
            (rpy[0] - 0.1).abs() < 1e-12
                && (rpy[1] + 0.2).abs() < 1e-12
                && (rpy[2] - 0.3).abs() < 1e-12
        );
    }
}
