//! A fixed-size Cholesky solver for the integrator's symmetric positive definite system
//! (mass matrix plus the implicit friction and end-stop terms): no allocation, no dependency.

use robot_model::MAX_JOINTS;

/// A square matrix of the largest robot.
pub(crate) type Square = [[f64; MAX_JOINTS]; MAX_JOINTS];

/// Solves `a x = b` for the leading `n x n` block of a symmetric positive definite `a`,
/// overwriting `b` with `x` (and `a` with its Cholesky factor). Returns false, leaving `b`
/// unusable, if `a` is not positive definite or holds a non-finite value.
pub(crate) fn cholesky_solve(a: &mut Square, b: &mut [f64; MAX_JOINTS], n: usize) -> bool {
    let n = n.min(MAX_JOINTS);
    for j in 0..n {
        let mut d = a[j][j];
        for k in 0..j {
            d -= a[j][k] * a[j][k];
        }
        if d.is_nan() || d <= 0.0 || d.is_infinite() {
            return false;
        }
        let d = d.sqrt();
        a[j][j] = d;
        for i in j + 1..n {
            let mut s = a[i][j];
            for k in 0..j {
                s -= a[i][k] * a[j][k];
            }
            a[i][j] = s / d;
        }
    }
    // Forward substitution L y = b, then back substitution L^T x = y.
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= a[i][k] * b[k];
        }
        b[i] = s / a[i][i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= a[k][i] * b[k];
        }
        b[i] = s / a[i][i];
    }
    b.iter().take(n).all(|x| x.is_finite())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panic is how a test fails
mod tests {
    use super::*;

    #[test]
    fn solves_a_small_spd_system() {
        let mut a = [[0.0; MAX_JOINTS]; MAX_JOINTS];
        a[0] = [4.0, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0];
        a[1] = [1.0, 3.0, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0];
        a[2] = [0.5, 0.2, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let a0 = a;
        let x = [1.0, -2.0, 0.5];
        let mut b = [0.0; MAX_JOINTS];
        for i in 0..3 {
            b[i] = (0..3).map(|k| a0[i][k] * x[k]).sum();
        }
        assert!(cholesky_solve(&mut a, &mut b, 3));
        for i in 0..3 {
            assert!((b[i] - x[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn refuses_indefinite_and_nan() {
        let mut a = [[0.0; MAX_JOINTS]; MAX_JOINTS];
        a[0][0] = -1.0;
        assert!(!cholesky_solve(&mut a, &mut [1.0; MAX_JOINTS], 1));
        let mut a = [[0.0; MAX_JOINTS]; MAX_JOINTS];
        a[0][0] = f64::NAN;
        assert!(!cholesky_solve(&mut a, &mut [1.0; MAX_JOINTS], 1));
    }
}
