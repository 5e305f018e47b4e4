//! Rectangular linear assignment (minimum-cost bipartite matching) on f64.
//!
//! The solver is the shortest augmenting path method (Jonker–Volgenant
//! family, as described by Crouse, "On implementing 2D rectangular
//! assignment algorithms", IEEE TAES 2016): one Dijkstra-like search per row
//! over reduced costs with dual potentials `u` (rows) and `v` (columns).
//! Wide matrices are solved as they are; tall ones are solved transposed, so
//! every row of the smaller side is assigned. Among columns of equal reduced
//! cost the search prefers the one reached first in its scan order and, at
//! equal cost, an unassigned column; this is the same deterministic
//! tie-breaking as SciPy's `linear_sum_assignment`, which TrackEval uses, so
//! tied problems resolve the same way.
//!
//! Costs must be finite (use a large finite value for "forbidden" and filter
//! afterwards). Reuse an [`AssignmentSolver`] to avoid re-allocating buffers
//! across many small problems.

use crate::{Error, Result};

/// Reusable buffers for [`AssignmentSolver::solve`].
#[derive(Debug, Default, Clone)]
pub struct AssignmentSolver {
    cost_t: Vec<f64>,
    u: Vec<f64>,
    v: Vec<f64>,
    shortest: Vec<f64>,
    path: Vec<usize>,
    col4row: Vec<usize>,
    row4col: Vec<usize>,
    sr: Vec<bool>,
    sc: Vec<bool>,
    remaining: Vec<usize>,
    pairs: Vec<(usize, usize)>,
}

const NONE: usize = usize::MAX;

impl AssignmentSolver {
    /// An empty solver; buffers grow on first use.
    pub fn new() -> Self {
        Self::default()
    }

    /// Minimum-cost assignment of the row-major `n_rows x n_cols` matrix
    /// `cost`. Returns `min(n_rows, n_cols)` pairs `(row, col)` sorted by row.
    ///
    /// Errors if `cost.len() != n_rows * n_cols` or a cost is not finite.
    pub fn solve(
        &mut self,
        cost: &[f64],
        n_rows: usize,
        n_cols: usize,
    ) -> Result<&[(usize, usize)]> {
        if Some(cost.len()) != n_rows.checked_mul(n_cols) {
            return Err(Error::invalid(
                "cost",
                format!(
                    "matrix has {} entries, expected {n_rows} x {n_cols}",
                    cost.len()
                ),
            ));
        }
        if let Some(i) = cost.iter().position(|c| !c.is_finite()) {
            return Err(Error::invalid(
                "cost",
                format!(
                    "entry ({}, {}) is not finite ({})",
                    i / n_cols.max(1),
                    i % n_cols.max(1),
                    cost[i]
                ),
            ));
        }
        self.pairs.clear();
        if n_rows == 0 || n_cols == 0 {
            return Ok(&self.pairs);
        }
        let transpose = n_cols < n_rows;
        let (nr, nc) = if transpose {
            (n_cols, n_rows)
        } else {
            (n_rows, n_cols)
        };
        let mut cost_t = std::mem::take(&mut self.cost_t);
        let c: &[f64] = if transpose {
            cost_t.clear();
            cost_t.reserve(nr * nc);
            for j in 0..n_cols {
                for i in 0..n_rows {
                    cost_t.push(cost[i * n_cols + j]);
                }
            }
            &cost_t
        } else {
            cost
        };
        self.solve_wide(c, nr, nc);
        if transpose {
            // col4row maps (transposed) row = original column to original row.
            for (orig_col, &orig_row) in self.col4row[..nr].iter().enumerate() {
                self.pairs.push((orig_row, orig_col));
            }
            self.pairs.sort_unstable();
        } else {
            for (row, &col) in self.col4row[..nr].iter().enumerate() {
                self.pairs.push((row, col));
            }
        }
        self.cost_t = cost_t;
        Ok(&self.pairs)
    }

    /// Solve with `nr <= nc`; fills `col4row[..nr]`.
    fn solve_wide(&mut self, cost: &[f64], nr: usize, nc: usize) {
        debug_assert!(nr <= nc);
        reset(&mut self.u, nr, 0.0);
        reset(&mut self.v, nc, 0.0);
        reset(&mut self.shortest, nc, f64::INFINITY);
        reset(&mut self.path, nc, NONE);
        reset(&mut self.col4row, nr, NONE);
        reset(&mut self.row4col, nc, NONE);
        reset(&mut self.sr, nr, false);
        reset(&mut self.sc, nc, false);
        reset(&mut self.remaining, nc, 0);

        for cur_row in 0..nr {
            let (sink, min_val) = self.augmenting_path(cost, nr, nc, cur_row);
            // Finite costs always admit a complete assignment of the rows.
            debug_assert!(sink != NONE);
            if sink == NONE {
                return;
            }
            // Update the dual variables.
            self.u[cur_row] += min_val;
            for i in 0..nr {
                if self.sr[i] && i != cur_row {
                    self.u[i] += min_val - self.shortest[self.col4row[i]];
                }
            }
            for j in 0..nc {
                if self.sc[j] {
                    self.v[j] -= min_val - self.shortest[j];
                }
            }
            // Augment along the path back to cur_row.
            let mut j = sink;
            loop {
                let i = self.path[j];
                self.row4col[j] = i;
                std::mem::swap(&mut self.col4row[i], &mut j);
                if i == cur_row {
                    break;
                }
            }
        }
    }

    /// One shortest augmenting path from `cur_row`; returns the sink column
    /// and the path length.
    fn augmenting_path(
        &mut self,
        cost: &[f64],
        nr: usize,
        nc: usize,
        cur_row: usize,
    ) -> (usize, f64) {
        let mut min_val = 0.0f64;
        let mut num_remaining = nc;
        // Columns are scanned in reverse index order at first; removing one
        // moves the last remaining into its slot.
        for (it, r) in self.remaining[..nc].iter_mut().enumerate() {
            *r = nc - it - 1;
        }
        self.sr[..nr].fill(false);
        self.sc[..nc].fill(false);
        self.shortest[..nc].fill(f64::INFINITY);

        let mut sink = NONE;
        let mut i = cur_row;
        while sink == NONE {
            let mut index = NONE;
            let mut lowest = f64::INFINITY;
            self.sr[i] = true;
            let row = &cost[i * nc..(i + 1) * nc];
            let ui = self.u[i];
            for it in 0..num_remaining {
                let j = self.remaining[it];
                let r = min_val + row[j] - ui - self.v[j];
                if r < self.shortest[j] {
                    self.path[j] = i;
                    self.shortest[j] = r;
                }
                let sj = self.shortest[j];
                if sj < lowest || (sj == lowest && self.row4col[j] == NONE) {
                    lowest = sj;
                    index = it;
                }
            }
            min_val = lowest;
            if index == NONE || !min_val.is_finite() {
                return (NONE, min_val);
            }
            let j = self.remaining[index];
            if self.row4col[j] == NONE {
                sink = j;
            } else {
                i = self.row4col[j];
            }
            self.sc[j] = true;
            num_remaining -= 1;
            self.remaining[index] = self.remaining[num_remaining];
        }
        (sink, min_val)
    }
}

fn reset<T: Copy>(v: &mut Vec<T>, n: usize, value: T) {
    v.clear();
    v.resize(n, value);
}

/// Minimum-cost assignment of a row-major `n_rows x n_cols` matrix of
/// finite costs: `min(n_rows, n_cols)` pairs `(row, col)` sorted by row.
/// See [`AssignmentSolver`] to reuse buffers.
pub fn linear_sum_assignment(
    cost: &[f64],
    n_rows: usize,
    n_cols: usize,
) -> Result<Vec<(usize, usize)>> {
    let mut solver = AssignmentSolver::new();
    Ok(solver.solve(cost, n_rows, n_cols)?.to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Minimum total cost over all assignments of min(r, c) pairs.
    fn brute_force(cost: &[f64], nr: usize, nc: usize) -> f64 {
        fn rec(
            cost: &[f64],
            nr: usize,
            nc: usize,
            row: usize,
            used: &mut Vec<bool>,
            skips: usize,
        ) -> f64 {
            if row == nr {
                return 0.0;
            }
            let mut best = f64::INFINITY;
            for j in 0..nc {
                if !used[j] {
                    used[j] = true;
                    best = best.min(cost[row * nc + j] + rec(cost, nr, nc, row + 1, used, skips));
                    used[j] = false;
                }
            }
            if skips > 0 {
                best = best.min(rec(cost, nr, nc, row + 1, used, skips - 1));
            }
            best
        }
        let skips = nr.saturating_sub(nc);
        rec(cost, nr, nc, 0, &mut vec![false; nc], skips)
    }

    fn check(cost: &[f64], nr: usize, nc: usize) -> std::result::Result<(), TestCaseError> {
        let pairs = linear_sum_assignment(cost, nr, nc).unwrap();
        prop_assert_eq!(pairs.len(), nr.min(nc));
        let mut rows = vec![false; nr];
        let mut cols = vec![false; nc];
        for &(i, j) in &pairs {
            prop_assert!(!rows[i] && !cols[j]);
            rows[i] = true;
            cols[j] = true;
        }
        prop_assert!(pairs.windows(2).all(|w| w[0].0 < w[1].0));
        let total: f64 = pairs.iter().map(|&(i, j)| cost[i * nc + j]).sum();
        let best = brute_force(cost, nr, nc);
        prop_assert!(
            (total - best).abs() < 1e-9 * (1.0 + best.abs()),
            "{} vs {}",
            total,
            best
        );
        Ok(())
    }

    fn arb_matrix() -> impl Strategy<Value = (usize, usize, Vec<f64>)> {
        (0usize..6, 0usize..6).prop_flat_map(|(r, c)| {
            (
                Just(r),
                Just(c),
                proptest::collection::vec(-10.0..10.0f64, r * c),
            )
        })
    }

    fn arb_int_matrix() -> impl Strategy<Value = (usize, usize, Vec<f64>)> {
        (1usize..6, 1usize..6).prop_flat_map(|(r, c)| {
            (
                Just(r),
                Just(c),
                proptest::collection::vec((0i32..3).prop_map(f64::from), r * c),
            )
        })
    }

    proptest! {
        #[test]
        fn optimal_on_random_matrices((r, c, m) in arb_matrix()) {
            check(&m, r, c)?;
        }

        #[test]
        fn optimal_with_many_ties((r, c, m) in arb_int_matrix()) {
            check(&m, r, c)?;
        }
    }

    #[test]
    fn known_problem() {
        // scipy's documentation example.
        let cost = [4.0, 1.0, 3.0, 2.0, 0.0, 5.0, 3.0, 2.0, 2.0];
        assert_eq!(
            linear_sum_assignment(&cost, 3, 3).unwrap(),
            vec![(0, 1), (1, 0), (2, 2)]
        );
        // Tall: 3 rows, 2 columns.
        let tall = [1.0, 9.0, 9.0, 9.0, 9.0, 1.0];
        assert_eq!(
            linear_sum_assignment(&tall, 3, 2).unwrap(),
            vec![(0, 0), (2, 1)]
        );
        assert!(linear_sum_assignment(&[], 0, 3).unwrap().is_empty());
    }

    /// Tie-heavy problems with the answers SciPy 1.17 `linear_sum_assignment`
    /// gives (the solver TrackEval calls): ties must resolve the same way.
    #[test]
    fn ties_resolve_like_scipy() {
        type Case<'a> = (usize, usize, &'a [f64], &'a [(usize, usize)]);
        let cases: [Case; 9] = [
            (
                3,
                3,
                &[2.0, 0.0, 0.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0],
                &[(0, 1), (1, 0), (2, 2)],
            ),
            (
                4,
                4,
                &[
                    0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 2.0, 2.0, 0.0, 0.0, 1.0, 1.0, 2.0, 1.0, 1.0,
                ],
                &[(0, 0), (1, 1), (2, 2), (3, 3)],
            ),
            (
                3,
                5,
                &[
                    1.0, 1.0, 1.0, 0.0, 2.0, 2.0, 2.0, 2.0, 0.0, 0.0, 1.0, 1.0, 2.0, 2.0, 0.0,
                ],
                &[(0, 2), (1, 3), (2, 4)],
            ),
            (
                5,
                3,
                &[
                    2.0, 0.0, 0.0, 2.0, 2.0, 0.0, 0.0, 0.0, 0.0, 2.0, 1.0, 1.0, 0.0, 1.0, 0.0,
                ],
                &[(0, 1), (1, 2), (2, 0)],
            ),
            (
                4,
                6,
                &[
                    2.0, 1.0, 0.0, 0.0, 2.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 2.0, 2.0, 0.0, 1.0,
                    1.0, 0.0, 0.0, 1.0, 2.0, 0.0, 2.0, 1.0,
                ],
                &[(0, 2), (1, 1), (2, 5), (3, 0)],
            ),
            (
                6,
                4,
                &[
                    0.0, 1.0, 2.0, 2.0, 1.0, 0.0, 2.0, 0.0, 2.0, 2.0, 1.0, 2.0, 2.0, 0.0, 2.0, 1.0,
                    0.0, 1.0, 2.0, 1.0, 1.0, 2.0, 1.0, 1.0,
                ],
                &[(0, 0), (1, 3), (2, 2), (3, 1)],
            ),
            (
                5,
                5,
                &[
                    0.0, 0.0, 2.0, 2.0, 0.0, 1.0, 2.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 0.0, 1.0, 2.0,
                    0.0, 2.0, 0.0, 0.0, 2.0, 0.0, 2.0, 0.0, 1.0,
                ],
                &[(0, 0), (1, 2), (2, 3), (3, 4), (4, 1)],
            ),
            (
                2,
                7,
                &[
                    2.0, 2.0, 1.0, 0.0, 0.0, 2.0, 1.0, 0.0, 2.0, 2.0, 2.0, 1.0, 2.0, 1.0,
                ],
                &[(0, 3), (1, 0)],
            ),
            (3, 4, &[0.0; 12], &[(0, 0), (1, 1), (2, 2)]),
        ];
        for (r, c, m, want) in cases {
            assert_eq!(
                linear_sum_assignment(m, r, c).unwrap(),
                want,
                "{r}x{c} {m:?}"
            );
        }
    }

    #[test]
    fn rejects_bad_input() {
        assert!(linear_sum_assignment(&[1.0, f64::NAN], 1, 2).is_err());
        assert!(linear_sum_assignment(&[1.0, f64::INFINITY], 1, 2).is_err());
        assert!(linear_sum_assignment(&[1.0, 2.0, 3.0], 2, 2).is_err());
    }

    #[test]
    fn reusable_solver() {
        let mut s = AssignmentSolver::new();
        assert_eq!(
            s.solve(&[0.0, 1.0, 1.0, 0.0], 2, 2).unwrap(),
            &[(0, 0), (1, 1)]
        );
        assert_eq!(
            s.solve(&[1.0, 0.0, 0.0, 1.0], 2, 2).unwrap(),
            &[(0, 1), (1, 0)]
        );
        assert_eq!(s.solve(&[5.0, 1.0, 7.0], 1, 3).unwrap(), &[(0, 1)]);
    }
}
