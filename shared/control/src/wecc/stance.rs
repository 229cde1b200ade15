//! Stance state from the footplate pressure sensors (paper, Methods: two
//! pressure sensors per footplate, heel and toe), with hysteresis and
//! debounce so that the gravity model does not chatter between stance cases.
//!
//! Pressures are normalized to 0..1 (the device's raw bytes are scaled where
//! they are decoded); arrays are `[right, left]`, indexed by [`Leg`].

use super::{Stance, WeccError};
use crate::Leg;

/// Small pressure, normalized, that blends the right-share ratio towards 0.5
/// when both feet are barely loaded; see [`right_share_from_pressure`].
pub const SHARE_SMOOTHING_PRESSURE: f64 = 0.02;

/// Contact detection thresholds, normalized pressure (0..1), and debounce.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StanceParams {
    /// A foot comes into contact when its heel or its toe exceeds this.
    pub on_threshold: f64,
    /// A foot leaves contact when both heel and toe are below this; must be
    /// below `on_threshold` (the gap is the hysteresis band).
    pub off_threshold: f64,
    /// Consecutive cycles (100 Hz) a change must be seen before it is taken;
    /// 0 and 1 both mean at once.
    pub min_hold_cycles: u32,
}

impl Default for StanceParams {
    /// A starting point to tune on the device: contact above 15 % of full
    /// scale, release below 8 %, 2 cycles (20 ms) of debounce, well below
    /// the ~100 ms double-support phase of slow walking.
    fn default() -> Self {
        StanceParams {
            on_threshold: 0.15,
            off_threshold: 0.08,
            min_hold_cycles: 2,
        }
    }
}

impl StanceParams {
    /// Checks the ranges and that `off_threshold < on_threshold`.
    pub fn validate(&self) -> Result<(), WeccError> {
        let unit = |field, value: f64| {
            if value.is_finite() && (0.0..=1.0).contains(&value) {
                Ok(())
            } else {
                Err(WeccError::InvalidParameter {
                    field,
                    joint: None,
                    value,
                    expected: "a normalized pressure in [0, 1]",
                })
            }
        };
        unit("stance.on_threshold", self.on_threshold)?;
        unit("stance.off_threshold", self.off_threshold)?;
        if self.off_threshold >= self.on_threshold {
            return Err(WeccError::ThresholdOrder {
                on: self.on_threshold,
                off: self.off_threshold,
            });
        }
        if self.min_hold_cycles > 100 {
            return Err(WeccError::InvalidParameter {
                field: "stance.min_hold_cycles",
                joint: None,
                value: f64::from(self.min_hold_cycles),
                expected: "at most 100 cycles (1 s at 100 Hz)",
            });
        }
        Ok(())
    }
}

/// Per-foot contact with hysteresis and debounce; see [`StanceParams`].
#[derive(Debug, Clone)]
pub struct StanceDetector {
    params: StanceParams,
    /// Debounced contact, `[right, left]`.
    contact: [bool; 2],
    /// Consecutive cycles the raw contact has disagreed with `contact`.
    pending: [u32; 2],
    rejected: u64,
}

impl StanceDetector {
    /// Starts with no contact: the first cycles after start-up confirm the
    /// feet, which takes `min_hold_cycles`.
    pub fn new(params: StanceParams) -> Result<Self, WeccError> {
        params.validate()?;
        Ok(StanceDetector {
            params,
            contact: [false; 2],
            pending: [0; 2],
            rejected: 0,
        })
    }

    /// One 100 Hz cycle. `heel` and `toe` are normalized pressures
    /// `[right, left]`. A foot with a non-finite reading keeps its previous
    /// contact, restarts its debounce and counts one rejected input.
    pub fn step(&mut self, heel: [f64; 2], toe: [f64; 2]) -> Stance {
        let hold = self.params.min_hold_cycles.max(1);
        for leg in Leg::ALL {
            let i = leg as usize;
            let (h, t) = (heel[i], toe[i]);
            if !h.is_finite() || !t.is_finite() {
                self.rejected += 1;
                self.pending[i] = 0;
                continue;
            }
            let raw = if self.contact[i] {
                h >= self.params.off_threshold || t >= self.params.off_threshold
            } else {
                h > self.params.on_threshold || t > self.params.on_threshold
            };
            if raw == self.contact[i] {
                self.pending[i] = 0;
            } else {
                self.pending[i] += 1;
                if self.pending[i] >= hold {
                    self.contact[i] = raw;
                    self.pending[i] = 0;
                }
            }
        }
        self.stance()
    }

    /// The current debounced stance.
    pub fn stance(&self) -> Stance {
        Stance::from_contacts(
            self.contact[Leg::Right as usize],
            self.contact[Leg::Left as usize],
        )
    }

    /// Whether `leg`'s foot is in (debounced) contact.
    pub fn contact(&self, leg: Leg) -> bool {
        self.contact[leg as usize]
    }

    /// Foot readings rejected as non-finite since construction.
    pub fn rejected_inputs(&self) -> u64 {
        self.rejected
    }

    /// Back to no contact (e.g. after the exoskeleton was lifted and re-fitted).
    pub fn reset(&mut self) {
        self.contact = [false; 2];
        self.pending = [0; 2];
    }
}

/// Fraction of the backpack weight the right leg carries in double stance,
/// from the heel + toe pressure of each foot (`[right, left]`, normalized;
/// negative readings count as 0, readings above 10⁶ as 10⁶).
///
/// `(p_r + ε/2) / (p_r + p_l + ε)` with ε = [`SHARE_SMOOTHING_PRESSURE`]: the
/// pressure ratio when the feet are loaded, blending continuously to 0.5 as
/// both pressures go to zero, so the gravity torques never jump with
/// pressure (a hard "0.5 below a threshold" fallback would). Always in
/// \[0, 1\]. `None` if any reading is non-finite (the caller holds its value).
pub fn right_share_from_pressure(heel: [f64; 2], toe: [f64; 2]) -> Option<f64> {
    if heel.iter().chain(toe.iter()).any(|p| !p.is_finite()) {
        return None;
    }
    // Capped so that absurd (but finite) readings cannot overflow the ratio.
    let load = |i: usize| heel[i].clamp(0.0, 1e6) + toe[i].clamp(0.0, 1e6);
    let (right, left) = (load(Leg::Right as usize), load(Leg::Left as usize));
    let eps = SHARE_SMOOTHING_PRESSURE;
    Some(((right + 0.5 * eps) / (right + left + eps)).clamp(0.0, 1.0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn params(hold: u32) -> StanceParams {
        StanceParams {
            on_threshold: 0.3,
            off_threshold: 0.1,
            min_hold_cycles: hold,
        }
    }

    fn detector(hold: u32) -> StanceDetector {
        StanceDetector::new(params(hold)).unwrap()
    }

    /// Same heel and toe pressure on each foot.
    fn step(d: &mut StanceDetector, right: f64, left: f64) -> Stance {
        d.step([right, left], [right, left])
    }

    #[test]
    fn every_transition_with_immediate_switching() {
        let mut d = detector(1);
        assert_eq!(d.stance(), Stance::None);
        assert_eq!(step(&mut d, 0.5, 0.0), Stance::Right);
        assert_eq!(step(&mut d, 0.5, 0.5), Stance::Double);
        assert_eq!(step(&mut d, 0.0, 0.5), Stance::Left);
        assert_eq!(step(&mut d, 0.0, 0.0), Stance::None);
        assert_eq!(step(&mut d, 0.0, 0.5), Stance::Left);
        assert_eq!(step(&mut d, 0.5, 0.5), Stance::Double);
        assert_eq!(step(&mut d, 0.5, 0.0), Stance::Right);
        assert_eq!(step(&mut d, 0.0, 0.0), Stance::None);
        assert_eq!(step(&mut d, 0.5, 0.5), Stance::Double);
        assert_eq!(step(&mut d, 0.0, 0.0), Stance::None);
    }

    #[test]
    fn zero_hold_means_immediate() {
        let mut d = detector(0);
        assert_eq!(step(&mut d, 0.5, 0.0), Stance::Right);
    }

    #[test]
    fn heel_or_toe_alone_makes_contact_and_both_must_release() {
        let mut d = detector(1);
        assert_eq!(d.step([0.5, 0.0], [0.0, 0.0]), Stance::Right);
        assert_eq!(d.step([0.5, 0.0], [0.0, 0.5]), Stance::Double);
        // Heel-off with the toe still loaded keeps contact (push-off).
        assert_eq!(d.step([0.0, 0.0], [0.5, 0.5]), Stance::Double);
        assert_eq!(d.step([0.0, 0.05], [0.05, 0.0]), Stance::None);
    }

    #[test]
    fn values_between_thresholds_keep_the_state() {
        let mut d = detector(1);
        for _ in 0..10 {
            assert_eq!(step(&mut d, 0.2, 0.2), Stance::None);
        }
        step(&mut d, 0.5, 0.5);
        for _ in 0..10 {
            assert_eq!(step(&mut d, 0.2, 0.2), Stance::Double);
        }
        // Exactly on a threshold is not past it.
        assert_eq!(step(&mut d, 0.1, 0.1), Stance::Double);
        let mut d = detector(1);
        assert_eq!(step(&mut d, 0.3, 0.3), Stance::None);
    }

    #[test]
    fn debounce_needs_consecutive_cycles() {
        let mut d = detector(3);
        assert_eq!(step(&mut d, 0.5, 0.0), Stance::None);
        assert_eq!(step(&mut d, 0.5, 0.0), Stance::None);
        assert_eq!(step(&mut d, 0.5, 0.0), Stance::Right);
        // Release is debounced too.
        assert_eq!(step(&mut d, 0.0, 0.0), Stance::Right);
        assert_eq!(step(&mut d, 0.0, 0.0), Stance::Right);
        assert_eq!(step(&mut d, 0.0, 0.0), Stance::None);
        // An interruption restarts the count.
        step(&mut d, 0.5, 0.0);
        step(&mut d, 0.5, 0.0);
        step(&mut d, 0.0, 0.0);
        assert_eq!(step(&mut d, 0.5, 0.0), Stance::None);
        assert_eq!(step(&mut d, 0.5, 0.0), Stance::None);
        assert_eq!(step(&mut d, 0.5, 0.0), Stance::Right);
    }

    #[test]
    fn chatter_across_both_thresholds_is_rejected() {
        let mut d = detector(2);
        for k in 0..50 {
            let p = if k % 2 == 0 { 0.9 } else { 0.0 };
            assert_eq!(step(&mut d, p, p), Stance::None, "cycle {k}");
        }
    }

    #[test]
    fn non_finite_reading_holds_that_foot_and_is_counted() {
        let mut d = detector(1);
        step(&mut d, 0.5, 0.5);
        assert_eq!(d.step([f64::NAN, 0.0], [0.0, 0.0]), Stance::Right);
        assert_eq!(d.rejected_inputs(), 1);
        assert_eq!(d.step([0.0, 0.0], [0.0, f64::INFINITY]), Stance::None);
        assert_eq!(d.rejected_inputs(), 2);
        assert!(!d.contact(Leg::Right) && !d.contact(Leg::Left));
    }

    #[test]
    fn params_are_checked() {
        StanceParams::default().validate().unwrap();
        let swapped = StanceParams {
            on_threshold: 0.1,
            off_threshold: 0.2,
            min_hold_cycles: 2,
        };
        let msg = StanceDetector::new(swapped).unwrap_err().to_string();
        assert!(
            msg.contains("off_threshold") && msg.contains("on_threshold"),
            "{msg}"
        );
        let nan = StanceParams {
            on_threshold: f64::NAN,
            ..StanceParams::default()
        };
        assert!(
            nan.validate()
                .unwrap_err()
                .to_string()
                .contains("stance.on_threshold")
        );
        let long = StanceParams {
            min_hold_cycles: 1000,
            ..StanceParams::default()
        };
        assert!(
            long.validate()
                .unwrap_err()
                .to_string()
                .contains("min_hold_cycles")
        );
    }

    #[test]
    fn share_is_half_without_load_and_follows_the_loaded_foot() {
        assert_eq!(right_share_from_pressure([0.0; 2], [0.0; 2]), Some(0.5));
        assert_eq!(right_share_from_pressure([0.4, 0.4], [0.1, 0.1]), Some(0.5));
        let right_only = right_share_from_pressure([0.8, 0.0], [0.8, 0.0]).unwrap();
        assert!(right_only > 0.98 && right_only <= 1.0);
        let left_heavy = right_share_from_pressure([0.2, 0.6], [0.0, 0.0]).unwrap();
        assert!((left_heavy - 0.25).abs() < 0.02);
        assert_eq!(right_share_from_pressure([f64::NAN, 0.0], [0.0; 2]), None);
        // A barely touching foot does not snap the share to 0 or 1.
        let touch = right_share_from_pressure([1e-6, 0.0], [0.0; 2]).unwrap();
        assert!((touch - 0.5).abs() < 1e-3);
    }

    proptest! {
        #[test]
        fn share_is_in_unit_range_and_continuous(
            heel in proptest::array::uniform2(-1.0..2.0f64),
            toe in proptest::array::uniform2(-1.0..2.0f64),
            dp in -1e-6..1e-6f64,
        ) {
            let s = right_share_from_pressure(heel, toe).unwrap();
            prop_assert!((0.0..=1.0).contains(&s));
            let s2 = right_share_from_pressure([heel[0] + dp, heel[1]], toe).unwrap();
            // Lipschitz bound of the smoothed ratio: 1/ε per unit pressure.
            prop_assert!((s - s2).abs() <= dp.abs() / SHARE_SMOOTHING_PRESSURE + 1e-12);
        }

        #[test]
        fn share_never_fails_on_finite_input(
            heel in proptest::array::uniform2(proptest::num::f64::NORMAL),
            toe in proptest::array::uniform2(proptest::num::f64::NORMAL),
        ) {
            let s = right_share_from_pressure(heel, toe).unwrap();
            prop_assert!(s.is_finite() && (0.0..=1.0).contains(&s));
        }
    }
}
