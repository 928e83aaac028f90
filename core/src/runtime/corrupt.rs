//! Wrong predictions on purpose: the oracle's stance changes corrupted in the ways a
//! predictor can be wrong, to show that the balance stage survives them.
//!
//! A [`Corruption`] turns a clip's true stance changes (what the oracle of predict mode
//! announces) into what a wrong predictor would announce: every change early or late
//! ([`Corruption::shift_s`]), scattered ([`Corruption::jitter_sd_s`]), steps announced on the
//! wrong foot, steps not announced at all, steps announced that the human never makes, and a
//! predictor that loses the phase mid-walk (the announced steps from some time on shifted by
//! half a step, as when the recognised primitive switches mid-stride). Steps are corrupted
//! as a whole (lift and touchdown together), so the announced sequence stays a sequence of
//! steps; the human's own changes (what the figures compare against) are not touched.
//! Deterministic for a seed.

use crate::mocap::mvn_stream::XorShift64;
use crate::mocap::stance::Stance;
use serde::{Deserialize, Serialize};

/// How the announced stance changes differ from the true ones.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Corruption {
    /// Every change announced this much later (s; negative: earlier).
    pub shift_s: f64,
    /// Standard deviation of a random shift per change (s).
    pub jitter_sd_s: f64,
    /// Share of the steps announced on the other foot (0..=1).
    pub wrong_foot_share: f64,
    /// Share of the steps not announced (0..=1).
    pub missing_share: f64,
    /// Steps announced that the human does not make, per second of clip (1/s).
    pub spurious_per_s: f64,
    /// From this clip time on (s), the announced steps are half a step late (a recognised
    /// primitive that switched mid-stride); `None`: no phase loss.
    pub phase_loss_at_s: Option<f64>,
    /// Seed of the random choices.
    pub seed: u64,
}

impl Default for Corruption {
    fn default() -> Self {
        Self {
            shift_s: 0.0,
            jitter_sd_s: 0.0,
            wrong_foot_share: 0.0,
            missing_share: 0.0,
            spurious_per_s: 0.0,
            phase_loss_at_s: None,
            seed: 1,
        }
    }
}

/// A corruption given as text (`mimic eval balance --corrupt`) that does not parse.
#[derive(Debug, thiserror::Error)]
#[error("corruption {text:?}: {source}")]
pub struct CorruptionParseError {
    /// The text given.
    pub text: String,
    /// What is wrong (the field and why).
    #[source]
    pub source: toml::de::Error,
}

impl std::str::FromStr for Corruption {
    type Err = CorruptionParseError;

    /// Parses comma-separated `field=value` pairs, e.g. `shift_s=0.2,seed=3`; fields not given
    /// keep their defaults, unknown fields are refused.
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        toml::from_str(&text.replace(',', "\n")).map_err(|source| CorruptionParseError {
            text: text.to_owned(),
            source,
        })
    }
}

/// A step: lift at `lift_s` onto `support`, touchdown at `touchdown_s`.
#[derive(Copy, Clone, Debug)]
struct Step {
    lift_s: f64,
    touchdown_s: f64,
    single: Stance,
}

fn other(single: Stance) -> Stance {
    match single {
        Stance::LS => Stance::RS,
        Stance::RS => Stance::LS,
        Stance::DS => Stance::DS,
    }
}

/// Gaussian sample (Box-Muller) from the generator.
fn normal(rng: &mut XorShift64) -> f64 {
    let u1 = rng.next_f64().max(1e-12);
    let u2 = rng.next_f64();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

impl Corruption {
    /// Whether it changes nothing.
    pub fn is_none(&self) -> bool {
        *self
            == Corruption {
                seed: self.seed,
                ..Corruption::default()
            }
    }

    /// The changes a predictor this wrong would announce for a clip of `duration_s` whose
    /// true changes are `changes` (`(time s, from, to)`, in order). Changes that are not part
    /// of a DS → single → DS step (a clip that starts or ends in single support) are kept
    /// as they are, shifted like the others.
    pub fn apply(
        &self,
        changes: &[(f64, Stance, Stance)],
        duration_s: f64,
    ) -> Vec<(f64, Stance, Stance)> {
        let mut rng = XorShift64::new(self.seed.max(1));
        let mut steps = Vec::new();
        let mut loose = Vec::new();
        let mut k = 0;
        while k < changes.len() {
            match (changes.get(k), changes.get(k + 1)) {
                (Some(&(t1, Stance::DS, single)), Some(&(t2, s2, Stance::DS)))
                    if single != Stance::DS && s2 == single =>
                {
                    steps.push(Step {
                        lift_s: t1,
                        touchdown_s: t2,
                        single,
                    });
                    k += 2;
                }
                (Some(&c), _) => {
                    loose.push(c);
                    k += 1;
                }
                (None, _) => break,
            }
        }
        let mean_step_s = if steps.len() > 1 {
            let (a, b) = (steps[0].lift_s, steps[steps.len() - 1].lift_s);
            (b - a) / (steps.len() - 1) as f64
        } else {
            0.6
        };
        let mut out: Vec<Step> = Vec::with_capacity(steps.len() * 2);
        for s in &steps {
            if rng.chance(self.missing_share.clamp(0.0, 1.0)) {
                continue;
            }
            let mut s = *s;
            if rng.chance(self.wrong_foot_share.clamp(0.0, 1.0)) {
                s.single = other(s.single);
            }
            out.push(s);
        }
        // Spurious steps: a short step on a random foot at a random time.
        let spurious = (self.spurious_per_s.max(0.0) * duration_s).round() as usize;
        for _ in 0..spurious {
            let t = rng.next_f64() * duration_s;
            let single = if rng.chance(0.5) {
                Stance::LS
            } else {
                Stance::RS
            };
            out.push(Step {
                lift_s: t,
                touchdown_s: t + 0.4 * mean_step_s.max(0.2),
                single,
            });
        }
        let mut announced: Vec<(f64, Stance, Stance)> = Vec::with_capacity(out.len() * 2);
        let shift = |t: f64, rng: &mut XorShift64| {
            let phase = match self.phase_loss_at_s {
                Some(at) if t >= at => 0.5 * mean_step_s,
                _ => 0.0,
            };
            t + self.shift_s + phase + self.jitter_sd_s.max(0.0) * normal(rng)
        };
        for s in &out {
            let lift = shift(s.lift_s, &mut rng);
            let touchdown = shift(s.touchdown_s, &mut rng).max(lift + 0.05);
            announced.push((lift, Stance::DS, s.single));
            announced.push((touchdown, s.single, Stance::DS));
        }
        for &(t, from, to) in &loose {
            announced.push((shift(t, &mut rng), from, to));
        }
        announced.retain(|(t, _, _)| t.is_finite() && *t >= 0.0);
        announced.sort_by(|a, b| a.0.total_cmp(&b.0));
        announced
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corruptions_parse_from_the_command_line_text() {
        let c: Corruption = "shift_s=0.2,wrong_foot_share=0.5,seed=3".parse().unwrap();
        assert_eq!(
            c,
            Corruption {
                shift_s: 0.2,
                wrong_foot_share: 0.5,
                seed: 3,
                ..Corruption::default()
            }
        );
        let e = "shift=0.2".parse::<Corruption>().unwrap_err();
        assert!(e.to_string().contains("shift"), "{e}");
        assert!("shift_s=fast".parse::<Corruption>().is_err());
    }

    fn walk() -> Vec<(f64, Stance, Stance)> {
        let mut v = Vec::new();
        for k in 0..6 {
            let t = 0.5 + 0.6 * k as f64;
            let single = if k % 2 == 0 { Stance::LS } else { Stance::RS };
            v.push((t, Stance::DS, single));
            v.push((t + 0.45, single, Stance::DS));
        }
        v
    }

    #[test]
    fn no_corruption_announces_the_true_changes() {
        let c = Corruption::default();
        assert!(c.is_none());
        assert_eq!(c.apply(&walk(), 4.0), walk());
    }

    #[test]
    fn each_kind_changes_what_is_announced() {
        let w = walk();
        let late = Corruption {
            shift_s: 0.1,
            ..Corruption::default()
        }
        .apply(&w, 4.0);
        assert!(late
            .iter()
            .zip(&w)
            .all(|(a, b)| (a.0 - b.0 - 0.1).abs() < 1e-12));
        let wrong = Corruption {
            wrong_foot_share: 1.0,
            ..Corruption::default()
        }
        .apply(&w, 4.0);
        assert!(wrong
            .iter()
            .zip(&w)
            .all(|(a, b)| a.2 == other(b.2) && a.1 == other(b.1)));
        let none = Corruption {
            missing_share: 1.0,
            ..Corruption::default()
        }
        .apply(&w, 4.0);
        assert!(none.is_empty());
        let extra = Corruption {
            spurious_per_s: 1.0,
            ..Corruption::default()
        }
        .apply(&w, 4.0);
        assert_eq!(extra.len(), w.len() + 8);
        let lost = Corruption {
            phase_loss_at_s: Some(2.0),
            ..Corruption::default()
        }
        .apply(&w, 4.0);
        assert_eq!(lost[0], w[0]);
        assert!((lost[w.len() - 1].0 - w[w.len() - 1].0 - 0.3).abs() < 1e-12);
        // Deterministic per seed.
        let j = Corruption {
            jitter_sd_s: 0.05,
            seed: 9,
            ..Corruption::default()
        };
        assert_eq!(j.apply(&w, 4.0), j.apply(&w, 4.0));
    }
}
