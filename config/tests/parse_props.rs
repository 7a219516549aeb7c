//! Properties of config parsing over mutated versions of the shipped default config: any
//! number replaced by any value (NaN, infinities, negatives, huge), any line dropped — the
//! loader never panics, and every refusal names the field (or the TOML line) at fault.

use cascade_config::FlightConfig;
use proptest::prelude::*;

const DEFAULT: &str = include_str!("../../configs/default.toml");

/// The byte ranges of the numbers on `key = number` lines.
fn numbers(text: &str) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut offset = 0;
    for line in text.split_inclusive('\n') {
        if let Some(eq) = line.find('=')
            && !line.trim_start().starts_with('#')
        {
            let value = line[eq + 1..].trim();
            let value = value.split('#').next().unwrap().trim();
            if value.parse::<f64>().is_ok() {
                let start = offset + eq + 1 + line[eq + 1..].find(value).unwrap();
                out.push((start, start + value.len()));
            }
        }
        offset += line.len();
    }
    out
}

fn odd_value() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("-inf".to_string()),
        Just("-1".to_string()),
        Just("0".to_string()),
        Just("1e300".to_string()),
        Just("\"text\"".to_string()),
        Just("[]".to_string()),
        (-1e6..1e6f64).prop_map(|x| format!("{x:e}")),
    ]
}

/// A refusal names what is wrong: a dotted field, or the TOML parser's line and column.
fn names_the_culprit(msg: &str) -> bool {
    msg.contains('.') && (msg.contains("line") || msg.contains('`') || msg.contains(':'))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn any_number_replaced_is_accepted_or_refused_by_name(pick in any::<prop::sample::Index>(), v in odd_value()) {
        let spots = numbers(DEFAULT);
        assert!(spots.len() > 20, "the default config has its numbers: {}", spots.len());
        let (a, b) = spots[pick.index(spots.len())];
        let text = format!("{}{}{}", &DEFAULT[..a], v, &DEFAULT[b..]);
        match FlightConfig::from_toml(&text, "mutated.toml") {
            Ok(cfg) => prop_assert!(cfg.validate().is_ok()),
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(names_the_culprit(&msg), "{msg}");
            }
        }
    }

    #[test]
    fn any_line_dropped_is_accepted_or_refused_by_name(pick in any::<prop::sample::Index>()) {
        let lines: Vec<&str> = DEFAULT.lines().collect();
        let i = pick.index(lines.len());
        let text: String = lines
            .iter()
            .enumerate()
            .filter(|(j, _)| *j != i)
            .map(|(_, l)| format!("{l}\n"))
            .collect();
        if let Err(e) = FlightConfig::from_toml(&text, "mutated.toml") {
            let msg = e.to_string();
            prop_assert!(names_the_culprit(&msg), "line {i} {:?}: {msg}", lines[i]);
        }
    }
}
