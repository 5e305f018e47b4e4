//! O(K) Cholesky solve of a symmetric positive-definite block-tridiagonal
//! system with 12×12 blocks (docs/design/trajectory-gp.md §7): each WNOA prior term
//! couples only adjacent knots, and measurements at knot times are unary,
//! so the Gauss–Newton Hessian has exactly this shape.

use nalgebra::{SMatrix, SVector};

use crate::{Error, Result};

/// One 12×12 block (6 pose + 6 velocity coordinates of a knot).
pub type Block12 = SMatrix<f64, 12, 12>;
/// One 12-vector.
pub type Vec12 = SVector<f64, 12>;

/// `L⁻¹ B` for a lower-triangular `L` with a positive diagonal (a Cholesky
/// factor), by forward substitution on all 12 columns at once; written out
/// because the generic nalgebra solve dominated the fit's profile.
fn lower_solve_block(l: &Block12, b: &Block12) -> Block12 {
    let ls = l.as_slice(); // column-major: L[i][k] = ls[k * 12 + i]
    let mut x = *b;
    let xs = x.as_mut_slice();
    for col in 0..12 {
        let c = &mut xs[col * 12..col * 12 + 12];
        for i in 0..12 {
            let mut v = c[i];
            for k in 0..i {
                v -= ls[k * 12 + i] * c[k];
            }
            c[i] = v / ls[i * 12 + i];
        }
    }
    x
}

/// Solves `H x = g` for the block-tridiagonal `H` with diagonal blocks
/// `diag[k]` and super-diagonal blocks `upper[k]` (coupling knot `k` to
/// `k + 1`, so `H[k][k+1] = upper[k]`, `H[k+1][k] = upper[k]ᵀ`).
///
/// Algorithm: `L₀L₀ᵀ = D₀`; `X_k = L_k⁻¹ B_k`, `L_{k+1}L_{k+1}ᵀ = D_{k+1} − X_kᵀX_k`;
/// forward substitution `y_{k+1} = L_{k+1}⁻¹ (g_{k+1} − X_kᵀ y_k)`, back
/// substitution `x_k = L_k⁻ᵀ (y_k − X_k x_{k+1})`.
///
/// Errors (`Invalid { field: "hessian" }`) name the first block whose
/// Schur complement is not positive definite (for example a knot without
/// any prior or measurement), or a length mismatch.
pub fn solve_block_tridiagonal(
    diag: &[Block12],
    upper: &[Block12],
    rhs: &[Vec12],
) -> Result<Vec<Vec12>> {
    let k_n = diag.len();
    if rhs.len() != k_n || upper.len() + 1 != k_n.max(1) {
        return Err(Error::invalid(
            "hessian",
            format!(
                "block-tridiagonal system with {} diagonal, {} upper and {} right-hand-side blocks",
                k_n,
                upper.len(),
                rhs.len()
            ),
        ));
    }
    if k_n == 0 {
        return Ok(Vec::new());
    }
    let not_pd = |k: usize| {
        Error::invalid(
            "hessian",
            format!("block {k} of {k_n} is not positive definite (a knot lacks prior or data)"),
        )
    };
    let mut ls: Vec<Block12> = Vec::with_capacity(k_n);
    let mut xs: Vec<Block12> = Vec::with_capacity(k_n.saturating_sub(1));
    let mut d = diag[0];
    for k in 0..k_n {
        let l = nalgebra::Cholesky::new(d).ok_or_else(|| not_pd(k))?.l();
        if k + 1 < k_n {
            let x = lower_solve_block(&l, &upper[k]);
            d = diag[k + 1] - x.tr_mul(&x);
            xs.push(x);
        }
        ls.push(l);
    }
    let mut y: Vec<Vec12> = Vec::with_capacity(k_n);
    for k in 0..k_n {
        let b = if k == 0 {
            rhs[0]
        } else {
            rhs[k] - xs[k - 1].transpose() * y[k - 1]
        };
        y.push(ls[k].solve_lower_triangular(&b).ok_or_else(|| not_pd(k))?);
    }
    let mut x = vec![Vec12::zeros(); k_n];
    for k in (0..k_n).rev() {
        let b = if k + 1 == k_n {
            y[k]
        } else {
            y[k] - xs[k] * x[k + 1]
        };
        x[k] = ls[k]
            .tr_solve_lower_triangular(&b)
            .ok_or_else(|| not_pd(k))?;
    }
    Ok(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn matches_dense_solve_and_rejects_singular() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for k_n in [1usize, 2, 5, 17] {
            // H = AᵀA + εI for a random block-bidiagonal A is SPD block-tridiagonal.
            let n = 12 * k_n;
            let mut a = DMatrix::<f64>::zeros(n, n);
            for k in 0..k_n {
                for i in 0..12 {
                    for j in 0..12 {
                        a[(12 * k + i, 12 * k + j)] = rng.random_range(-1.0..1.0);
                        if k + 1 < k_n {
                            a[(12 * k + i, 12 * (k + 1) + j)] = rng.random_range(-1.0..1.0);
                        }
                    }
                }
            }
            let h = a.transpose() * &a + DMatrix::identity(n, n) * 0.1;
            let g: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let diag: Vec<Block12> = (0..k_n)
                .map(|k| h.fixed_view::<12, 12>(12 * k, 12 * k).into_owned())
                .collect();
            let upper: Vec<Block12> = (0..k_n.saturating_sub(1))
                .map(|k| h.fixed_view::<12, 12>(12 * k, 12 * (k + 1)).into_owned())
                .collect();
            let rhs: Vec<Vec12> = (0..k_n)
                .map(|k| Vec12::from_column_slice(&g[12 * k..12 * k + 12]))
                .collect();
            let x = solve_block_tridiagonal(&diag, &upper, &rhs).unwrap();
            let dense = h
                .clone()
                .cholesky()
                .unwrap()
                .solve(&nalgebra::DVector::from_vec(g));
            for k in 0..k_n {
                for i in 0..12 {
                    assert!((x[k][i] - dense[12 * k + i]).abs() < 1e-8 * (1.0 + dense.amax()));
                }
            }
        }
        let mut diag = vec![Block12::identity(); 3];
        diag[1][(4, 4)] = 0.0;
        let e = solve_block_tridiagonal(&diag, &[Block12::zeros(); 2], &[Vec12::zeros(); 3])
            .unwrap_err();
        assert!(e.to_string().contains("block 1 of 3"), "{e}");
    }
}
