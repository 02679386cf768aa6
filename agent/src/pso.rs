//! Particle swarm optimization over a box, with feasibility rules instead of
//! penalty weights for hard constraints: a candidate with a smaller constraint
//! violation wins; between feasible ones, the smaller objective wins (Deb's rules).
//!
//! The evaluation callback may project the candidate it is given (it receives the
//! position mutably), which is how the planner keeps the speed bound exact. All
//! buffers live in the `Pso` value and are reused across solves.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::budget::Budget;
use crate::score::{Score, SolveStats};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PsoConfig {
    pub particles: usize,
    pub iterations: usize,
    pub inertia: f64,
    pub cognitive: f64,
    pub social: f64,
}

impl Default for PsoConfig {
    fn default() -> Self {
        Self {
            particles: 32,
            iterations: 60,
            inertia: 0.72,
            cognitive: 1.49,
            social: 1.49,
        }
    }
}

impl PsoConfig {
    /// The swarm of the gradient solver's rescue: half the particles for a
    /// quarter of the iterations (an eighth of the evaluations). Measured on
    /// the recorded OPT2 problems (`cargo bench -p agent --bench solvers`), it
    /// leaves as many of them feasible as the whole swarm did (98.6 % at 25
    /// agents, 88.8 % against 88.9 % at 100) at an eighth of the cost.
    pub fn rescue(&self) -> Self {
        Self {
            particles: self.particles.div_ceil(2).max(2),
            iterations: self.iterations.div_ceil(4).max(1),
            ..*self
        }
    }
}

#[derive(Debug, Clone, Default)]
pub struct Pso {
    pos: Vec<f64>,
    vel: Vec<f64>,
    pbest: Vec<f64>,
    pscore: Vec<Score>,
    gbest: Vec<f64>,
}

impl Pso {
    /// Minimizes over `[lo, hi]`. `init` fills particle `k`'s start position (it is
    /// clamped into the box); `eval` scores (and may project) a position. Returns the
    /// best position found (in `best`) with its score.
    #[allow(clippy::too_many_arguments)]
    pub fn minimize(
        &mut self,
        cfg: &PsoConfig,
        lo: &[f64],
        hi: &[f64],
        rng: &mut ChaCha8Rng,
        budget: &mut dyn Budget,
        mut init: impl FnMut(usize, &mut ChaCha8Rng, &mut [f64]),
        mut eval: impl FnMut(&mut [f64]) -> Score,
        best: &mut Vec<f64>,
    ) -> (Score, SolveStats) {
        let d = lo.len();
        let s = cfg.particles.max(1);
        self.pos.resize(s * d, 0.0);
        self.vel.resize(s * d, 0.0);
        self.pbest.resize(s * d, 0.0);
        self.pscore.clear();
        self.pscore.resize(s, Score::WORST);
        self.gbest.resize(d, 0.0);
        let mut gscore = Score::WORST;
        let mut stats = SolveStats::default();

        // The budget is asked before every evaluation but the first: on a busy
        // machine one iteration of the swarm can take longer than the margin a
        // realtime step keeps before its deadline.
        for k in 0..s {
            if k > 0 && budget.exhausted() {
                stats.cut_short = true;
                break;
            }
            let x = &mut self.pos[k * d..(k + 1) * d];
            init(k, rng, x);
            for j in 0..d {
                x[j] = x[j].clamp(lo[j], hi[j]);
                let span = hi[j] - lo[j];
                self.vel[k * d + j] = rng.random_range(-0.05..=0.05) * span;
            }
            let sc = eval(x);
            stats.evaluations += 1;
            self.pbest[k * d..(k + 1) * d].copy_from_slice(x);
            self.pscore[k] = sc;
            if sc.better_than(&gscore) {
                gscore = sc;
                self.gbest.copy_from_slice(x);
            }
        }

        'swarm: for _ in 0..cfg.iterations {
            if stats.cut_short {
                break;
            }
            stats.iterations += 1;
            for k in 0..s {
                if budget.exhausted() {
                    stats.cut_short = true;
                    break 'swarm;
                }
                for j in 0..d {
                    let i = k * d + j;
                    let r1: f64 = rng.random();
                    let r2: f64 = rng.random();
                    let span = hi[j] - lo[j];
                    let v = cfg.inertia * self.vel[i]
                        + cfg.cognitive * r1 * (self.pbest[i] - self.pos[i])
                        + cfg.social * r2 * (self.gbest[j] - self.pos[i]);
                    let vmax = 0.25 * span;
                    self.vel[i] = v.clamp(-vmax, vmax);
                    self.pos[i] = (self.pos[i] + self.vel[i]).clamp(lo[j], hi[j]);
                }
                let x = &mut self.pos[k * d..(k + 1) * d];
                let sc = eval(x);
                stats.evaluations += 1;
                if sc.better_than(&self.pscore[k]) {
                    self.pscore[k] = sc;
                    self.pbest[k * d..(k + 1) * d].copy_from_slice(x);
                    if sc.better_than(&gscore) {
                        gscore = sc;
                        self.gbest.copy_from_slice(x);
                    }
                }
            }
        }
        best.clear();
        best.extend_from_slice(&self.gbest);
        (gscore, stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::budget::Unlimited;
    use crate::score::FEASIBLE_TOL;
    use rand::SeedableRng;

    fn sphere(seed: u64) -> (Vec<f64>, Score) {
        let mut pso = Pso::default();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let lo = vec![-5.0; 4];
        let hi = vec![5.0; 4];
        let mut best = Vec::new();
        let (sc, _) = pso.minimize(
            &PsoConfig::default(),
            &lo,
            &hi,
            &mut rng,
            &mut Unlimited,
            |_, rng, x| x.iter_mut().for_each(|v| *v = rng.random_range(-5.0..5.0)),
            |x| Score {
                objective: x.iter().map(|v| (v - 1.0) * (v - 1.0)).sum(),
                // Feasible only for x0 >= 2.
                violation: (2.0 - x[0]).max(0.0),
            },
            &mut best,
        );
        (best, sc)
    }

    #[test]
    fn finds_constrained_minimum() {
        let (best, sc) = sphere(7);
        assert!(sc.violation <= FEASIBLE_TOL);
        assert!((best[0] - 2.0).abs() < 0.05, "{best:?}");
        assert!((best[1] - 1.0).abs() < 0.05, "{best:?}");
    }

    #[test]
    fn a_budget_stops_the_swarm_between_two_evaluations() {
        // Exhausted at its (m+1)-th ask: m + 1 evaluations (the first is never
        // asked for), in the initial swarm (5) or in an iteration (40).
        for m in [0usize, 5, 40] {
            let mut pso = Pso::default();
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let mut asks = 0;
            let mut budget = || {
                asks += 1;
                asks > m
            };
            let mut best = Vec::new();
            let (sc, stats) = pso.minimize(
                &PsoConfig::default(),
                &[-1.0; 2],
                &[1.0; 2],
                &mut rng,
                &mut budget,
                |k, _, x| x.fill(k as f64 / 40.0),
                |x| Score {
                    objective: x[0] * x[0],
                    violation: 0.0,
                },
                &mut best,
            );
            assert!(stats.cut_short);
            assert_eq!(stats.evaluations as usize, m + 1, "m {m}");
            assert_eq!(stats.iterations, u32::from(m >= 32), "m {m}");
            assert!(sc.objective.is_finite() && best.len() == 2);
        }
    }

    #[test]
    fn same_seed_same_result() {
        assert_eq!(sphere(42), sphere(42));
        assert_ne!(sphere(42).0, sphere(43).0);
    }

    #[test]
    fn feasibility_rules() {
        let feas = Score {
            objective: 10.0,
            violation: 0.0,
        };
        let infeas = Score {
            objective: 0.0,
            violation: 0.1,
        };
        assert!(feas.better_than(&infeas));
        assert!(!infeas.better_than(&feas));
        let nan = Score {
            objective: f64::NAN,
            violation: f64::NAN,
        };
        assert!(!nan.better_than(&Score::WORST));
    }
}
