//! The seam for random decisions made *inside* a step.
//!
//! Only two such decisions exist in the paper's environments: RWARE's new request after a delivery
//! and BPUSH's agent processing order. Environments ask a [`StepChance`] for them, so a test can
//! script them (golden replays) while normal play draws them from the instance's [`Rng`].

use crate::rng::Rng;
use std::collections::VecDeque;

/// Source of in-step random decisions.
pub trait StepChance {
    /// Choose one element of `candidates` (non-empty, ascending). The default source picks
    /// uniformly.
    fn pick(&mut self, candidates: &[u32]) -> u32;
    /// Fill `order` with a permutation of `0..order.len()`: the order in which agents are moved.
    fn order(&mut self, order: &mut [usize]);
}

impl StepChance for Rng {
    fn pick(&mut self, candidates: &[u32]) -> u32 {
        candidates[self.below(candidates.len())]
    }
    fn order(&mut self, order: &mut [usize]) {
        for (i, o) in order.iter_mut().enumerate() {
            *o = i;
        }
        self.shuffle(order);
    }
}

/// Replays recorded decisions in sequence. A recorded decision that is not legal (a pick that is
/// not a candidate, an order that is not a permutation) or a missing one is remembered in
/// [`ScriptedChance::error`] and answered with a legal fallback, so the caller can report it.
#[derive(Debug, Default, Clone)]
pub struct ScriptedChance {
    /// Recorded picks, consumed front to back.
    pub picks: VecDeque<u32>,
    /// Recorded orders, consumed front to back.
    pub orders: VecDeque<Vec<usize>>,
    /// The first problem met, if any.
    pub error: Option<String>,
}

impl ScriptedChance {
    /// A script with the given picks and orders.
    pub fn new(picks: impl IntoIterator<Item = u32>, orders: impl IntoIterator<Item = Vec<usize>>) -> Self {
        ScriptedChance { picks: picks.into_iter().collect(), orders: orders.into_iter().collect(), error: None }
    }
    fn fail(&mut self, msg: String) {
        if self.error.is_none() {
            self.error = Some(msg);
        }
    }
}

impl StepChance for ScriptedChance {
    fn pick(&mut self, candidates: &[u32]) -> u32 {
        match self.picks.pop_front() {
            Some(p) if candidates.contains(&p) => p,
            Some(p) => {
                self.fail(format!("scripted pick {p} is not among the candidates {candidates:?}"));
                candidates[0]
            }
            None => {
                self.fail("the env asked for a pick but the script has none left".into());
                candidates[0]
            }
        }
    }
    fn order(&mut self, order: &mut [usize]) {
        match self.orders.pop_front() {
            Some(o) => {
                let mut sorted = o.clone();
                sorted.sort_unstable();
                if sorted != (0..order.len()).collect::<Vec<_>>() {
                    self.fail(format!("scripted order {o:?} is not a permutation of 0..{}", order.len()));
                    for (i, x) in order.iter_mut().enumerate() {
                        *x = i;
                    }
                } else {
                    order.copy_from_slice(&o);
                }
            }
            None => {
                self.fail("the env asked for an order but the script has none left".into());
                for (i, x) in order.iter_mut().enumerate() {
                    *x = i;
                }
            }
        }
    }
}
