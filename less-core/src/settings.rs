//! Valid ranges of every numeric setting of an experiment file. A setting outside its range would not fail
//! loudly later: a share of 0 trains on no labels and still reports an mIoU, a share of 1.5 silently labels
//! every point, a negative learning rate climbs the loss. So each config struct states its ranges here and
//! [`crate::experiment::Experiment`] checks them when the file is read, naming the key and the range.

use std::fmt::Display;

/// A setting outside its valid range: its dotted key, its value, and the range in words.
#[derive(Clone, Debug, PartialEq)]
pub struct OutOfRange {
    pub key: String,
    pub value: String,
    pub range: String,
}

impl std::fmt::Display for OutOfRange {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "`{}` = {} is out of range: {}", self.key, self.value, self.range)
    }
}

/// Collects the violations of one resolved config, keys prefixed by where the struct sits in the file.
#[derive(Default)]
pub struct Ranges {
    prefix: Vec<String>,
    pub violations: Vec<OutOfRange>,
}

impl Ranges {
    pub fn new() -> Ranges {
        Ranges::default()
    }

    /// Check the fields of a nested struct under `key` (e.g. `train`, then `net`).
    pub fn within(&mut self, key: &str, f: impl FnOnce(&mut Ranges)) {
        self.prefix.push(key.to_string());
        f(self);
        self.prefix.pop();
    }

    fn push(&mut self, key: &str, value: impl Display, range: String) {
        let mut full = self.prefix.clone();
        full.push(key.to_string());
        self.violations.push(OutOfRange { key: full.join("."), value: value.to_string(), range });
    }

    /// A condition the ranges below cannot state (a multiple of, an order between two keys).
    pub fn require(&mut self, key: &str, ok: bool, value: impl Display, range: &str) {
        if !ok {
            self.push(key, value, range.to_string());
        }
    }

    /// An integer in `[min, max]`.
    pub fn int(&mut self, key: &str, v: usize, min: usize, max: usize, what: &str) {
        if v < min || v > max {
            self.push(key, v, format!("{what} must be in {min}..={max}"));
        }
    }

    /// A finite real in `lo < v <= hi` (`lo_open`) or `lo <= v <= hi`, `hi` inclusive unless `hi_open`.
    pub fn real(&mut self, key: &str, v: f64, (lo, lo_open): (f64, bool), (hi, hi_open): (f64, bool), what: &str) {
        let above = if lo_open { v > lo } else { v >= lo };
        let below = if hi_open { v < hi } else { v <= hi };
        if !(v.is_finite() && above && below) {
            let (l, h) = (if lo_open { "(" } else { "[" }, if hi_open { ")" } else { "]" });
            let hi_text = if hi.is_infinite() { "inf".to_string() } else { hi.to_string() };
            self.push(key, v, format!("{what} must be finite and in {l}{lo}, {hi_text}{h}"));
        }
    }

    /// A finite real strictly above 0.
    pub fn positive(&mut self, key: &str, v: f64, what: &str) {
        self.real(key, v, (0.0, true), (f64::INFINITY, true), what);
    }

    /// A share in `[0, 1)`, `(0, 1]` or similar: a finite real between 0 and 1 with the stated openness.
    pub fn share(&mut self, key: &str, v: f64, lo_open: bool, hi_open: bool, what: &str) {
        self.real(key, v, (0.0, lo_open), (1.0, hi_open), what);
    }
}

/// A config whose numeric settings have stated ranges.
pub trait Checked {
    fn check_ranges(&self, r: &mut Ranges);

    /// Every violation of this config, keys relative to it.
    fn violations(&self) -> Vec<OutOfRange> {
        let mut r = Ranges::new();
        self.check_ranges(&mut r);
        r.violations
    }
}

/// Steps, batch sizes, grid sizes: above this they are typos (a 10^9-step run is 15 years on these
/// machines), and the arithmetic on them stays far from overflow.
pub const MAX_COUNT: usize = 1 << 30;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_name_the_key_the_value_and_the_range() {
        let mut r = Ranges::new();
        r.within("train", |r| {
            r.positive("lr", -1e-3, "a learning rate");
            r.positive("lr_final", 1e-4, "a learning rate");
            r.int("batch", 0, 1, 64, "scans per batch");
            r.share("decay_at", 7.0, false, false, "a share of the steps");
            r.share("noise", f64::NAN, false, true, "a share");
        });
        let v = r.violations;
        assert_eq!(v.len(), 4, "{v:?}");
        assert_eq!(v[0].key, "train.lr");
        assert_eq!(
            v[0].to_string(),
            "`train.lr` = -0.001 is out of range: a learning rate must be finite and in (0, inf)"
        );
        assert_eq!(v[1].to_string(), "`train.batch` = 0 is out of range: scans per batch must be in 1..=64");
        assert_eq!(
            v[2].to_string(),
            "`train.decay_at` = 7 is out of range: a share of the steps must be finite and in [0, 1]"
        );
        assert!(v[3].to_string().contains("NaN") && v[3].range.contains("[0, 1)"), "{}", v[3]);
    }
}
