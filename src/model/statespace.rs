//! Small dense state-space realisations and filtering.
use faer::{c64, Mat};

/// `x[t+1] = A x[t] + B u[t]`, `y[t] = C x[t] + D u[t]`, SISO, dense row-major A.
#[derive(Debug, Clone)]
pub struct StateSpace {
    /// State dimension.
    pub n: usize,
    /// Row-major n x n.
    pub a: Vec<f64>,
    /// Input vector (n).
    pub b: Vec<f64>,
    /// Output row (n).
    pub c: Vec<f64>,
    /// Feedthrough.
    pub d: f64,
}

impl StateSpace {
    /// The static gain `y = d u` (no states).
    pub fn gain(d: f64) -> Self {
        StateSpace { n: 0, a: Vec::new(), b: Vec::new(), c: Vec::new(), d }
    }

    /// Output for input `u` from zero initial state.
    pub fn filter(&self, u: &[f64]) -> Vec<f64> {
        let n = self.n;
        let mut x = vec![0.0; n];
        let mut next = vec![0.0; n];
        let mut y = Vec::with_capacity(u.len());
        for &ut in u {
            y.push(self.output(&x, ut));
            self.step(&x, ut, &mut next);
            std::mem::swap(&mut x, &mut next);
        }
        y
    }

    /// `C x + D u` for state `x`.
    pub fn output(&self, x: &[f64], u: f64) -> f64 {
        dot(&self.c, x) + self.d * u
    }

    /// `C x` for state `x` (the output without feedthrough).
    pub fn state_output(&self, x: &[f64]) -> f64 {
        dot(&self.c, x)
    }

    /// `next = A x + B u`.
    pub fn step(&self, x: &[f64], u: f64, next: &mut [f64]) {
        let n = self.n;
        for (i, xi) in next.iter_mut().enumerate().take(n) {
            *xi = dot(&self.a[i * n..(i + 1) * n], x) + self.b[i] * u;
        }
    }

    /// Series connection: `other` after `self` (`y = other(self(u))`).
    pub fn then(&self, other: &StateSpace) -> StateSpace {
        let (n1, n2) = (self.n, other.n);
        let n = n1 + n2;
        let mut a = vec![0.0; n * n];
        for i in 0..n1 {
            a[i * n..i * n + n1].copy_from_slice(&self.a[i * n1..(i + 1) * n1]);
        }
        for i in 0..n2 {
            let row = (n1 + i) * n;
            for j in 0..n1 {
                a[row + j] = other.b[i] * self.c[j];
            }
            a[row + n1..row + n].copy_from_slice(&other.a[i * n2..(i + 1) * n2]);
        }
        let mut b = self.b.clone();
        b.extend(other.b.iter().map(|&bi| bi * self.d));
        let mut c: Vec<f64> = self.c.iter().map(|&cj| other.d * cj).collect();
        c.extend_from_slice(&other.c);
        StateSpace { n, a, b, c, d: other.d * self.d }
    }

    /// Multiply the output by `k` (scales C and D).
    pub fn scale_output(&mut self, k: f64) {
        self.c.iter_mut().for_each(|c| *c *= k);
        self.d *= k;
    }

    /// Eigenvalues of A (`NaN` entries if the eigensolver fails to converge).
    pub fn eigenvalues(&self) -> Vec<c64> {
        eigenvalues_row_major(self.n, &self.a)
    }
}

/// Eigenvalues of a row-major `n x n` matrix; `NaN` entries if the solver fails.
pub(crate) fn eigenvalues_row_major(n: usize, a: &[f64]) -> Vec<c64> {
    if n == 0 {
        return Vec::new();
    }
    let m = Mat::from_fn(n, n, |i, j| a[i * n + j]);
    m.eigenvalues().unwrap_or_else(|_| vec![c64::new(f64::NAN, f64::NAN); n])
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}
