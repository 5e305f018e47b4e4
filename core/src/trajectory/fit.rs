//! Gauss–Newton fit of one track's GP trajectory (knots at the box times)
//! with Cauchy-weighted (IRLS) box measurements and the O(K)
//! block-tridiagonal solve.

#![allow(non_snake_case)]

use nalgebra::{Isometry3, Matrix3, SMatrix, Translation3, UnitQuaternion, Vector3, Vector6};

use super::blocktri::{Block12, Vec12, solve_block_tridiagonal};
use super::gp::{Knot, Trajectory, prior_error};
use super::{RefineConfig, TrackBox};
use crate::geometry::frames::wrap_angle;
use crate::lie;
use crate::{Error, Result};

/// What one fit produced.
#[derive(Debug, Clone)]
pub struct FitOutput {
    pub trajectory: Trajectory,
    /// Final IRLS weight (0..1] of each box's position and heading residual.
    pub position_weights: Vec<f64>,
    pub rotation_weights: Vec<f64>,
    pub iterations: usize,
}

/// `T_enu_box` of a box: translation `(x, y, z)`, rotation `yaw` about +z.
pub fn box_pose_enu(b: &TrackBox) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(b.x, b.y, b.z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), b.yaw_rad),
    )
}

fn cauchy_weight(s: f64, c: f64) -> f64 {
    1.0 / (1.0 + s / (c * c))
}

/// Initial knots: box poses, velocities from the boxes' velocities when
/// given, else from central differences of the positions; yaw rate from
/// differences of the (already flip-resolved) yaws.
fn initial_knots(boxes: &[TrackBox]) -> Vec<Knot> {
    let n = boxes.len();
    (0..n)
        .map(|k| {
            let (a, b) = (k.saturating_sub(1), (k + 1).min(n - 1));
            let dt = (boxes[b].t_us - boxes[a].t_us) as f64 * 1e-6;
            let (v_enu, yaw_rate) = if dt > 0.0 {
                let v = Vector3::new(
                    (boxes[b].x - boxes[a].x) / dt,
                    (boxes[b].y - boxes[a].y) / dt,
                    0.0,
                );
                (v, wrap_angle(boxes[b].yaw_rad - boxes[a].yaw_rad) / dt)
            } else {
                (Vector3::zeros(), 0.0)
            };
            let v_enu = boxes[k]
                .velocity_enu_mps
                .map(|v| Vector3::new(v[0], v[1], 0.0))
                .unwrap_or(v_enu);
            let T_enu_box = box_pose_enu(&boxes[k]);
            let v_body = T_enu_box.rotation.inverse() * v_enu;
            Knot {
                t_us: boxes[k].t_us,
                T_v_enu: T_enu_box.inverse(),
                varpi: -lie::join(&v_body, &Vector3::new(0.0, 0.0, yaw_rate)),
            }
        })
        .collect()
}

/// Whitens a prior term in place: rows become `Lᵀ (·)` with
/// `L Lᵀ = Q(Δt)⁻¹`, so that `eᵀ Q⁻¹ e = |Lᵀ e|²`. Per degree of freedom i,
/// `Q⁻¹` couples rows i and i + 6 through `(1/q_i) [[12/Δt³, −6/Δt²], [−6/Δt², 4/Δt]]`,
/// whose upper Cholesky factor is `[[√a, b/√a], [0, 1/√(q_i Δt)]]`.
fn whiten_prior(
    e: &mut SMatrix<f64, 12, 1>,
    f: &mut SMatrix<f64, 12, 12>,
    g: &mut SMatrix<f64, 12, 12>,
    dt: f64,
    qc: &[f64; 6],
) {
    for i in 0..6 {
        let a = 12.0 / (dt * dt * dt * qc[i]);
        let sa = a.sqrt();
        let b_over = -6.0 / (dt * dt * qc[i]) / sa;
        let c = 1.0 / (qc[i] * dt).sqrt();
        e[i] = sa * e[i] + b_over * e[i + 6];
        e[i + 6] *= c;
        for m in [&mut *f, &mut *g] {
            for j in 0..12 {
                m[(i, j)] = sa * m[(i, j)] + b_over * m[(i + 6, j)];
                m[(i + 6, j)] *= c;
            }
        }
    }
}

/// Fits a trajectory to `boxes` (sorted by strictly increasing `t_us`, yaws
/// flip-resolved). Errors when `boxes` is empty, unsorted, or the normal
/// equations are singular.
pub fn fit_boxes(boxes: &[TrackBox], cfg: &RefineConfig) -> Result<FitOutput> {
    if boxes.is_empty() {
        return Err(Error::invalid("boxes", "a track needs at least one box"));
    }
    if let Some(i) = (1..boxes.len()).find(|&i| boxes[i].t_us <= boxes[i - 1].t_us) {
        return Err(Error::invalid(
            "boxes",
            format!(
                "box {i} at {} us does not come after box {} at {} us",
                boxes[i].t_us,
                i - 1,
                boxes[i - 1].t_us
            ),
        ));
    }
    let n = boxes.len();
    let meas_inv: Vec<Isometry3<f64>> = boxes.iter().map(box_pose_enu).collect(); // T_enu_box = T_meas⁻¹
    let mut knots = initial_knots(boxes);
    let sp = cfg.sigma_position_m;
    let sr = cfg.sigma_rotation_rad;
    let inv_s = Vector6::new(
        1.0 / sp[0],
        1.0 / sp[1],
        1.0 / sp[2],
        1.0 / sr[0],
        1.0 / sr[1],
        1.0 / sr[2],
    );
    let mut wp = vec![1.0; n];
    let mut wr = vec![1.0; n];
    let mut wv = vec![1.0; n];
    let mut iterations = 0;
    let mut diag = vec![Block12::zeros(); n];
    let mut upper = vec![Block12::zeros(); n - 1];
    let mut rhs = vec![Vec12::zeros(); n];
    for it in 0..cfg.max_iterations {
        iterations = it + 1;
        diag.iter_mut().for_each(|d| *d = Block12::zeros());
        upper.iter_mut().for_each(|d| *d = Block12::zeros());
        rhs.iter_mut().for_each(|d| *d = Vec12::zeros());
        for k in 0..n {
            let kn = &knots[k];
            // Pose: e = ln(T_k T_meas⁻¹)^∨, ∂e/∂δT_k = 𝒥(e)⁻¹.
            let e = lie::log(&(kn.T_v_enu * meas_inv[k]));
            let ew = e.component_mul(&inv_s);
            wp[k] = cauchy_weight(ew.fixed_rows::<3>(0).norm_squared(), cfg.cauchy_c);
            wr[k] = cauchy_weight(ew.fixed_rows::<3>(3).norm_squared(), cfg.cauchy_c);
            let mut w = Vector6::zeros();
            for i in 0..6 {
                w[i] = inv_s[i] * inv_s[i] * if i < 3 { wp[k] } else { wr[k] };
            }
            let j = lie::left_jacobian_inv(&e);
            let jtw = j.transpose() * SMatrix::<f64, 6, 6>::from_diagonal(&w);
            let mut dpose = diag[k].fixed_view_mut::<6, 6>(0, 0);
            dpose += jtw * j;
            let mut g = rhs[k].fixed_rows_mut::<6>(0);
            g -= jtw * e;
            // Box velocity: e = ρ(ϖ_k) + C_k v_enu; ∂e/∂δφ = −(C_k v)^, ∂e/∂ρ(ϖ) = 1.
            if let Some(v) = boxes[k].velocity_enu_mps {
                let cv = kn.T_v_enu.rotation * Vector3::new(v[0], v[1], 0.0);
                let ev = lie::rho(&kn.varpi) + cv;
                let s = 1.0 / (cfg.sigma_velocity_mps * cfg.sigma_velocity_mps);
                wv[k] = cauchy_weight(ev.norm_squared() * s, cfg.cauchy_c);
                let ws = wv[k] * s;
                let mut jv = SMatrix::<f64, 3, 12>::zeros();
                jv.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-lie::hat(&cv)));
                jv.fixed_view_mut::<3, 3>(0, 6)
                    .copy_from(&Matrix3::identity());
                diag[k] += jv.transpose() * jv * ws;
                rhs[k] -= jv.transpose() * ev * ws;
            }
            // Non-holonomic soft prior: lateral and vertical body velocity ≈ 0.
            let snh = 1.0 / (cfg.sigma_nonholonomic_mps * cfg.sigma_nonholonomic_mps);
            for i in [7usize, 8] {
                diag[k][(i, i)] += snh;
                rhs[k][i] -= kn.varpi[i - 6] * snh;
            }
            // Weak zero-velocity prior keeps a lone knot well-posed.
            let sw = 1.0 / (cfg.sigma_velocity_prior * cfg.sigma_velocity_prior);
            for i in 6..12 {
                diag[k][(i, i)] += sw;
                rhs[k][i] -= kn.varpi[i - 6] * sw;
            }
        }
        for k in 0..n.saturating_sub(1) {
            let (mut e, mut f, mut g) = prior_error(&knots[k], &knots[k + 1]);
            let dt = (knots[k + 1].t_us - knots[k].t_us) as f64 * 1e-6;
            whiten_prior(&mut e, &mut f, &mut g, dt, &cfg.qc_diag);
            diag[k] += f.tr_mul(&f);
            diag[k + 1] += g.tr_mul(&g);
            upper[k] += f.tr_mul(&g);
            rhs[k] -= f.tr_mul(&e);
            rhs[k + 1] -= g.tr_mul(&e);
        }
        let delta = solve_block_tridiagonal(&diag, &upper, &rhs)?;
        let mut step = 0.0f64;
        for (kn, d) in knots.iter_mut().zip(&delta) {
            let dt: Vector6<f64> = d.fixed_rows::<6>(0).into_owned();
            kn.T_v_enu = lie::exp(&dt) * kn.T_v_enu;
            kn.varpi += d.fixed_rows::<6>(6);
            step = step.max(d.amax());
        }
        if step < cfg.convergence_step {
            break;
        }
    }
    Ok(FitOutput {
        trajectory: Trajectory {
            knots,
            max_extrapolation_us: cfg.max_extrapolation_us,
        },
        position_weights: wp,
        rotation_weights: wr,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::super::gp::q_inverse;
    use super::*;

    #[test]
    fn whitening_reproduces_the_information_matrix() {
        let qc = [0.5, 0.05, 0.01, 0.001, 0.001, 0.05];
        let dt = 0.1;
        let mut e = SMatrix::<f64, 12, 1>::from_fn(|i, _| (i as f64 * 0.37).sin());
        let mut f = SMatrix::<f64, 12, 12>::from_fn(|i, j| ((i * 12 + j) as f64 * 0.11).cos());
        let mut g = SMatrix::<f64, 12, 12>::identity();
        let qi = q_inverse(dt, &qc);
        let want_h = f.transpose() * qi * f;
        let want_c = (e.transpose() * qi * e)[0];
        let want_r = f.transpose() * qi * e;
        whiten_prior(&mut e, &mut f, &mut g, dt, &qc);
        let scale = want_h.amax();
        assert!((f.tr_mul(&f) - want_h).amax() < 1e-9 * scale);
        assert!((e.norm_squared() - want_c).abs() < 1e-9 * want_c);
        assert!((f.tr_mul(&e) - want_r).amax() < 1e-9 * scale);
        assert!((g.tr_mul(&g) - qi).amax() < 1e-9 * qi.amax());
    }
}
