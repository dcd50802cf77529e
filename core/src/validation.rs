//! The one validation error of every configuration check (scenario, vehicle, controller,
//! guidance, links, command line): it names the key, the value and the rule broken, and prints
//! as `key = value: rule`, e.g. `controller.alpha = 1.3: must be in (0, 1)`.

use std::fmt::Display;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key} = {value}: {rule}")]
pub struct ValidationError {
    /// The dotted key (`vehicle_link.state_timeout_s`) or flag (`--speedup`).
    pub key: String,
    /// The offending value as written back (`NaN`, `-1`, `"host:port"`).
    pub value: String,
    /// What the value must be (`must be > 0`).
    pub rule: String,
}

impl ValidationError {
    pub fn new(key: impl Into<String>, value: impl Display, rule: impl Into<String>) -> Self {
        ValidationError {
            key: key.into(),
            value: value.to_string(),
            rule: rule.into(),
        }
    }
}

/// The modules whose errors are text take a validation error as its message.
impl From<ValidationError> for String {
    fn from(error: ValidationError) -> Self {
        error.to_string()
    }
}

/// `value` when `ok` holds for it and it is finite; else the error `key = value: rule`.
pub fn check(key: &str, value: f64, ok: bool, rule: &str) -> Result<f64, ValidationError> {
    if value.is_finite() && ok {
        Ok(value)
    } else {
        Err(ValidationError::new(key, value, rule))
    }
}

/// A rule one value must keep, as [`positive`], [`non_negative`] and [`finite`] are: the value
/// when it keeps the rule, else the error naming key, value and rule. Lists of checks are
/// tables of (key, value, rule).
pub type Rule = fn(&str, f64) -> Result<f64, ValidationError>;

/// A finite value > 0 (`must be > 0`).
pub fn positive(key: &str, value: f64) -> Result<f64, ValidationError> {
    check(key, value, value > 0.0, "must be > 0")
}

/// A finite value >= 0 (`must be >= 0`).
pub fn non_negative(key: &str, value: f64) -> Result<f64, ValidationError> {
    check(key, value, value >= 0.0, "must be >= 0")
}

/// Any finite value (`must be finite`).
pub fn finite(key: &str, value: f64) -> Result<f64, ValidationError> {
    check(key, value, true, "must be finite")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_key_value_and_rule() {
        let error = positive("vehicle_link.state_timeout_s", -0.5).unwrap_err();
        assert_eq!(error.key, "vehicle_link.state_timeout_s");
        assert_eq!(error.value, "-0.5");
        assert_eq!(error.rule, "must be > 0");
        assert_eq!(
            error.to_string(),
            "vehicle_link.state_timeout_s = -0.5: must be > 0"
        );
        assert_eq!(positive("k", 2.0), Ok(2.0));
    }

    #[test]
    fn non_finite_values_never_pass() {
        for value in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert!(positive("k", value).is_err());
            assert!(non_negative("k", value).is_err());
            assert!(finite("k", value).is_err());
            assert!(check("k", value, true, "any").is_err());
        }
        assert_eq!(non_negative("k", 0.0), Ok(0.0));
        assert_eq!(
            non_negative("k", -1.0).unwrap_err().to_string(),
            "k = -1: must be >= 0"
        );
    }
}
