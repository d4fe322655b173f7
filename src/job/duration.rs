//! Wall-clock durations as users write them: "90s", "30m", "1h", "23h50m", "1d2h", or plain seconds.

use std::time::Duration;

/// Parse a duration: a sequence of `<number><unit>` with units d, h, m, s (a bare number is
/// seconds). Returns a message saying what is allowed on failure.
pub fn parse_duration(text: &str) -> Result<Duration, String> {
    let t = text.trim();
    let allowed =
        "a duration such as \"90s\", \"30m\", \"2h\", \"23h50m\" or \"1d\" (units d, h, m, s)";
    if t.is_empty() {
        return Err(format!("empty duration; expected {allowed}"));
    }
    if let Ok(secs) = t.parse::<f64>() {
        return if secs.is_finite() && secs > 0.0 {
            Ok(Duration::from_secs_f64(secs))
        } else {
            Err(format!("\"{text}\" is not positive; expected {allowed}"))
        };
    }
    let mut total = 0.0f64;
    let mut num = String::new();
    let mut seen_unit = false;
    for ch in t.chars() {
        if ch.is_ascii_digit() || ch == '.' {
            num.push(ch);
        } else {
            let scale = match ch {
                'd' => 86400.0,
                'h' => 3600.0,
                'm' => 60.0,
                's' => 1.0,
                _ => {
                    return Err(format!(
                        "\"{text}\": unknown unit '{ch}'; expected {allowed}"
                    ))
                }
            };
            let v: f64 = num.parse().map_err(|_| {
                format!("\"{text}\": missing number before '{ch}'; expected {allowed}")
            })?;
            total += v * scale;
            num.clear();
            seen_unit = true;
        }
    }
    if !num.is_empty() || !seen_unit {
        return Err(format!(
            "\"{text}\": a number without a unit; expected {allowed}"
        ));
    }
    if total <= 0.0 {
        return Err(format!("\"{text}\" is not positive; expected {allowed}"));
    }
    Ok(Duration::from_secs_f64(total))
}

/// clap value parser for `--max-wall`.
pub fn parse_duration_arg(text: &str) -> Result<Duration, String> {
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
}
