//! Random TOML-ish mutations of good jobs never panic: parsing, validation, conversion to a
//! Scene and the check report either succeed or return a `JobError`.

use lbdem::job::check::report;
use lbdem::job::spec::JobSpec;
use proptest::prelude::*;

const JOBS: [&str; 3] = [
    include_str!("../../jobs/quick/deposition-dense.toml"),
    include_str!("../../jobs/paper/collapse-dense.toml"),
    include_str!("../../jobs/validation/poiseuille.toml"),
];

/// Fragments that stress the parser and validator: numbers at the edges, wrong types, TOML syntax.
const FRAGMENTS: [&str; 28] = [
    "0",
    "-1",
    "0.5",
    "1e308",
    "-1e308",
    "1e-320",
    "nan",
    "inf",
    "-inf",
    "\"auto\"",
    "\"30m\"",
    "\"\"",
    "[]",
    "[0.0, 0.0]",
    "[1, 2, 3]",
    "{ }",
    "true",
    "=",
    "[",
    "]",
    "{",
    "}",
    "\n",
    "#",
    ".",
    "\"",
    "\n[[walls]]\n",
    "\nname = \"w\"\n",
];

#[derive(Debug, Clone)]
enum Mutation {
    /// Replace the byte range at `pos` (fraction of the text) of length `len` by a fragment.
    Replace { pos: f64, len: usize, frag: usize },
    /// Delete a line.
    DeleteLine { line: f64 },
    /// Duplicate a line.
    DuplicateLine { line: f64 },
    /// Replace the n-th number-looking token by a fragment.
    Number { nth: usize, frag: usize },
    /// Insert random printable characters.
    Insert { pos: f64, text: String },
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (0.0..1.0f64, 0usize..8, 0..FRAGMENTS.len())
            .prop_map(|(pos, len, frag)| Mutation::Replace { pos, len, frag }),
        (0.0..1.0f64).prop_map(|line| Mutation::DeleteLine { line }),
        (0.0..1.0f64).prop_map(|line| Mutation::DuplicateLine { line }),
        (0usize..60, 0..FRAGMENTS.len()).prop_map(|(nth, frag)| Mutation::Number { nth, frag }),
        (0.0..1.0f64, "[ -~]{0,6}").prop_map(|(pos, text)| Mutation::Insert { pos, text }),
    ]
}

fn floor_char(s: &str, mut i: usize) -> usize {
    i = i.min(s.len());
    while !s.is_char_boundary(i) {
        i -= 1;
    }
    i
}

fn apply(text: &str, m: &Mutation) -> String {
    match m {
        Mutation::Replace { pos, len, frag } => {
            let a = floor_char(text, (pos * text.len() as f64) as usize);
            let b = floor_char(text, a + len);
            format!("{}{}{}", &text[..a], FRAGMENTS[*frag], &text[b..])
        }
        Mutation::DeleteLine { line } | Mutation::DuplicateLine { line } => {
            let mut lines: Vec<&str> = text.lines().collect();
            let i = ((line * lines.len() as f64) as usize).min(lines.len().saturating_sub(1));
            if matches!(m, Mutation::DeleteLine { .. }) {
                lines.remove(i);
            } else {
                let l = lines[i];
                lines.insert(i, l);
            }
            lines.join("\n")
        }
        Mutation::Number { nth, frag } => {
            let bytes = text.as_bytes();
            let mut starts = Vec::new();
            let mut i = 0;
            while i < bytes.len() {
                if bytes[i].is_ascii_digit() && (i == 0 || !bytes[i - 1].is_ascii_alphanumeric()) {
                    let s = i;
                    while i < bytes.len()
                        && (bytes[i].is_ascii_alphanumeric()
                            || matches!(bytes[i], b'.' | b'-' | b'+'))
                    {
                        i += 1;
                    }
                    starts.push((s, i));
                }
                i += 1;
            }
            if starts.is_empty() {
                return text.to_string();
            }
            let (a, b) = starts[nth % starts.len()];
            format!("{}{}{}", &text[..a], FRAGMENTS[*frag], &text[b..])
        }
        Mutation::Insert { pos, text: ins } => {
            let a = floor_char(text, (pos * text.len() as f64) as usize);
            format!("{}{}{}", &text[..a], ins, &text[a..])
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 3000, ..ProptestConfig::default() })]

    #[test]
    fn mutated_jobs_never_panic(job in 0..JOBS.len(), ms in prop::collection::vec(mutation(), 1..4)) {
        let mut text = JOBS[job].to_string();
        for m in &ms {
            text = apply(&text, m);
        }
        match JobSpec::parse(&text, "fuzz.toml") {
            Ok(spec) => {
                if let Ok(scene) = spec.to_scene() {
                    let r = report(&spec, &scene);
                    let _ = r.to_string();
                }
                let _ = spec.to_toml();
            }
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(msg.contains("fuzz.toml"), "{}", msg);
                prop_assert!(!e.issues().is_empty());
            }
        }
    }
}

#[test]
fn resolved_job_round_trips_through_toml() {
    for text in JOBS {
        let spec = JobSpec::parse(text, "x.toml").unwrap();
        let again = JobSpec::parse(&spec.to_toml(), "x.toml").unwrap();
        let (mut a, mut b) = (spec.clone(), again.clone());
        a.origin = None;
        b.origin = None;
        assert_eq!(a, b);
    }
}
