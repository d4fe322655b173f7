//! Wall-clock durations as users write them: "90s", "30m", "1h", "23h50m", "1d2h", or plain seconds.
//!
//! [`parse_duration`] reads the command line's `--max-wall`; the job file's
//! `checkpoint.every_wall` ([`crate::job::spec::WallDuration`]) shares [`sum_units`], the
//! `<number><unit>` reader, and words its errors for the job file.

use std::time::Duration;

/// What a duration may be, as error messages say it.
pub const ALLOWED: &str =
    "a duration such as \"90s\", \"30m\", \"2h\", \"23h50m\" or \"1d\" (units d, h, m, s)";

/// A duration that [`parse_duration`] refuses: the text as given and what is wrong with it; the
/// message ends with what is allowed ([`ALLOWED`]).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum DurationError {
    /// Nothing but white space.
    #[error("empty duration; expected {}", ALLOWED)]
    Empty,
    /// Zero, negative or not finite.
    #[error("\"{text}\" is not positive; expected {}", ALLOWED)]
    NotPositive {
        /// The text as given.
        text: String,
    },
    /// A character that is neither a digit, a '.' nor one of the units d, h, m, s.
    #[error("\"{text}\": unknown unit '{unit}'; expected {}", ALLOWED)]
    UnknownUnit {
        /// The text as given.
        text: String,
        /// The character.
        unit: char,
    },
    /// A unit with no number (or a malformed one) before it.
    #[error("\"{text}\": missing number before '{unit}'; expected {}", ALLOWED)]
    MissingNumber {
        /// The text as given.
        text: String,
        /// The unit.
        unit: char,
    },
    /// Digits at the end with no unit after them (and not the whole text: a bare number is
    /// seconds).
    #[error("\"{text}\": a number without a unit; expected {}", ALLOWED)]
    NoUnit {
        /// The text as given.
        text: String,
    },
}

/// Why a sequence of `<number><unit>` does not read: see [`sum_units`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UnitError {
    /// A character that is neither a digit, a '.' nor one of d, h, m, s.
    UnknownUnit(char),
    /// A unit with no number (or a malformed one) before it.
    MissingNumber(char),
    /// Digits at the end without a unit, or no unit at all.
    NoUnit,
}

/// The seconds of a non-empty, trimmed sequence of `<number><unit>` (units d, h, m, s; at least
/// one unit, none left without).
pub fn sum_units(text: &str) -> Result<f64, UnitError> {
    let mut total = 0.0f64;
    let mut num = String::new();
    let mut seen_unit = false;
    for ch in text.chars() {
        if ch.is_ascii_digit() || ch == '.' {
            num.push(ch);
        } else {
            let scale = match ch {
                'd' => 86400.0,
                'h' => 3600.0,
                'm' => 60.0,
                's' => 1.0,
                _ => return Err(UnitError::UnknownUnit(ch)),
            };
            let v: f64 = num.parse().map_err(|_| UnitError::MissingNumber(ch))?;
            total += v * scale;
            num.clear();
            seen_unit = true;
        }
    }
    if !num.is_empty() || !seen_unit {
        return Err(UnitError::NoUnit);
    }
    Ok(total)
}

/// Parse a duration: a sequence of `<number><unit>` with units d, h, m, s (a bare number is
/// seconds). It must be positive.
pub fn parse_duration(text: &str) -> Result<Duration, DurationError> {
    let t = text.trim();
    let text = text.to_string();
    if t.is_empty() {
        return Err(DurationError::Empty);
    }
    if let Ok(secs) = t.parse::<f64>() {
        return if secs.is_finite() && secs > 0.0 {
            Ok(Duration::from_secs_f64(secs))
        } else {
            Err(DurationError::NotPositive { text })
        };
    }
    let total = sum_units(t).map_err(|e| match e {
        UnitError::UnknownUnit(unit) => DurationError::UnknownUnit {
            text: text.clone(),
            unit,
        },
        UnitError::MissingNumber(unit) => DurationError::MissingNumber {
            text: text.clone(),
            unit,
        },
        UnitError::NoUnit => DurationError::NoUnit { text: text.clone() },
    })?;
    if total <= 0.0 {
        return Err(DurationError::NotPositive { text });
    }
    Ok(Duration::from_secs_f64(total))
}

/// clap value parser for `--max-wall`.
pub fn parse_duration_arg(text: &str) -> Result<Duration, DurationError> {
    parse_duration(text)
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn durations() {
        assert_eq!(
            parse_duration("23h50m").unwrap(),
            Duration::from_secs(23 * 3600 + 50 * 60)
        );
        assert_eq!(parse_duration("90s").unwrap(), Duration::from_secs(90));
        assert_eq!(parse_duration("1.5h").unwrap(), Duration::from_secs(5400));
        assert_eq!(parse_duration("30").unwrap(), Duration::from_secs(30));
        assert!(parse_duration("5x").is_err());
        assert!(parse_duration("h").is_err());
        assert!(parse_duration("0m").is_err());
        assert!(parse_duration("12m3").is_err());
    }

    #[test]
    fn messages_name_the_text_and_what_is_allowed() {
        let e = parse_duration("5x").unwrap_err();
        assert_eq!(
            e,
            DurationError::UnknownUnit {
                text: "5x".into(),
                unit: 'x'
            }
        );
        assert_eq!(
            e.to_string(),
            format!("\"5x\": unknown unit 'x'; expected {ALLOWED}")
        );
        assert_eq!(
            parse_duration(" ").unwrap_err().to_string(),
            format!("empty duration; expected {ALLOWED}")
        );
        assert_eq!(
            parse_duration("0m").unwrap_err().to_string(),
            format!("\"0m\" is not positive; expected {ALLOWED}")
        );
        assert_eq!(
            parse_duration("h").unwrap_err().to_string(),
            format!("\"h\": missing number before 'h'; expected {ALLOWED}")
        );
        assert_eq!(
            parse_duration("12m3").unwrap_err().to_string(),
            format!("\"12m3\": a number without a unit; expected {ALLOWED}")
        );
    }
}
