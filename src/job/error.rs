//! Errors of job files, with the file, line, column, key path and value of every problem.
//!
//! Bad input gets an error naming the file, the key, the line and what is allowed
//! (docs/design.md, "Job files"). Parse, type and unknown-key errors carry the byte span `toml`
//! reports; semantic errors find the span of their key by walking the document once more as a
//! spanned tree ([`toml::de::DeTable`]), so both point at a line. Validation collects every
//! problem it finds into one [`JobError::Invalid`], not just the first.

use std::fmt;
use std::ops::Range;
use std::path::PathBuf;

use toml::de::{DeTable, DeValue};

/// One problem in a job file.
#[derive(Clone, Debug, PartialEq)]
pub struct Issue {
    /// Key path, such as `fluid.tau`, `walls[0].normal` or `particles.place[1].position[2]`.
    pub key: String,
    /// 1-based line of the key in the file, when it appears there.
    pub line: Option<usize>,
    /// 1-based column (in characters) of the key.
    pub column: Option<usize>,
    /// The offending value as written (or as resolved), when there is one.
    pub value: Option<String>,
    /// What is wrong and what is allowed.
    pub message: String,
}

impl fmt::Display for Issue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.line, self.column) {
            (Some(l), Some(c)) => write!(f, "{l}:{c}: ")?,
            (Some(l), None) => write!(f, "{l}: ")?,
            _ => {}
        }
        write!(f, "`{}`", self.key)?;
        if let Some(v) = &self.value {
            write!(f, " = {v}")?;
        }
        write!(f, ": {}", self.message)
    }
}

/// Everything that can go wrong reading, validating or resolving a job.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// The job file could not be read.
    #[error("{}: cannot read job file: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is not a valid job: one or more [`Issue`]s, each with its line and key.
    #[error("{}", render_invalid(file, issues))]
    Invalid {
        /// The job file (or `<input>` for text that came from elsewhere).
        file: PathBuf,
        /// Every problem found.
        issues: Vec<Issue>,
    },
    /// `[start] from` chains form a cycle.
    #[error("{}", render_cycle(chain))]
    Cycle {
        /// The jobs along the chain, the first repeated at the end.
        chain: Vec<PathBuf>,
    },
    /// The checkpoint a fork starts from (a run folder's final checkpoint, or a checkpoint
    /// file) does not open, so the job stored in it cannot be inherited.
    #[error("{}: `start.from`: {source}", job.display())]
    ParentCheckpoint {
        /// The job whose `[start] from` names it.
        job: PathBuf,
        /// Why it does not open (the message names the checkpoint).
        source: Box<crate::checkpoint::CheckpointError>,
    },
    /// The job stored in a run's checkpoint is not TOML, so a resume cannot be checked against
    /// it.
    #[error("{}: the job stored in {} is not TOML, so the resume cannot be checked: {source}; run with --fresh to start over", job.display(), checkpoint.display())]
    StoredJobNotToml {
        /// The job being resumed.
        job: PathBuf,
        /// The checkpoint.
        checkpoint: PathBuf,
        /// The TOML error.
        source: Box<toml::de::Error>,
    },
    /// A resume would run other physics than the checkpoint's: only `[time]`, `[checkpoint]`,
    /// `[output]`, `[stability]` and `name` may change.
    #[error("{}: the job's physics changed since {} was written: {} differ (only [time], [checkpoint] and [output] may change on resume); run with --fresh to start over, or give the job a new name", job.display(), checkpoint.display(), tables(changed))]
    PhysicsChanged {
        /// The job being resumed.
        job: PathBuf,
        /// The checkpoint it would resume.
        checkpoint: PathBuf,
        /// The top-level keys (tables) that differ, sorted.
        changed: Vec<String>,
    },
}

fn render_invalid(file: &std::path::Path, issues: &[Issue]) -> String {
    let mut s = String::new();
    for (i, issue) in issues.iter().enumerate() {
        if i > 0 {
            s.push('\n');
        }
        let sep = if issue.line.is_some() { "" } else { " " };
        s.push_str(&format!("{}:{sep}{issue}", file.display()));
    }
    if issues.len() > 1 {
        s.push_str(&format!(
            "\n{} problems in {}",
            issues.len(),
            file.display()
        ));
    }
    s
}

fn render_cycle(chain: &[PathBuf]) -> String {
    let names: Vec<String> = chain.iter().map(|p| p.display().to_string()).collect();
    format!(
        "{}: `start.from` forms a cycle of parent jobs: {}",
        names.first().map(String::as_str).unwrap_or("?"),
        names.join(" -> ")
    )
}

impl JobError {
    /// The issues of an [`JobError::Invalid`] error (empty for the other kinds).
    pub fn issues(&self) -> &[Issue] {
        match self {
            JobError::Invalid { issues, .. } => issues,
            _ => &[],
        }
    }

    /// The key paths named by this error.
    pub fn keys(&self) -> Vec<&str> {
        match self {
            JobError::Invalid { issues, .. } => issues.iter().map(|i| i.key.as_str()).collect(),
            JobError::Cycle { .. } | JobError::ParentCheckpoint { .. } => vec!["start.from"],
            JobError::Io { .. }
            | JobError::StoredJobNotToml { .. }
            | JobError::PhysicsChanged { .. } => vec![],
        }
    }

    /// A single-issue error.
    pub fn single(file: impl Into<PathBuf>, issue: Issue) -> Self {
        JobError::Invalid {
            file: file.into(),
            issues: vec![issue],
        }
    }
}

/// One step of a key path.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PathSeg {
    /// A table key.
    Key(String),
    /// An array index.
    Index(usize),
}

/// Render a key path as `a.b[2].c`.
pub fn render_path(path: &[PathSeg]) -> String {
    let mut s = String::new();
    for seg in path {
        match seg {
            PathSeg::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(k);
            }
            PathSeg::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

/// Parse `a.b[2].c` into segments.
pub fn parse_path(path: &str) -> Vec<PathSeg> {
    let mut out = Vec::new();
    for part in path.split('.') {
        let mut rest = part;
        if let Some(b) = rest.find('[') {
            if b > 0 {
                out.push(PathSeg::Key(rest[..b].to_string()));
            }
            rest = &rest[b..];
            while let Some(stripped) = rest.strip_prefix('[') {
                let end = stripped.find(']').unwrap_or(stripped.len());
                if let Ok(i) = stripped[..end].parse() {
                    out.push(PathSeg::Index(i));
                }
                rest = stripped.get(end + 1..).unwrap_or("");
            }
        } else if !rest.is_empty() {
            out.push(PathSeg::Key(rest.to_string()));
        }
    }
    out
}

/// The text of a job file with span lookups: byte offset to line and column, key path to span,
/// byte offset to the deepest key path that contains it.
pub struct SourceMap<'a> {
    text: &'a str,
    tree: Option<DeTable<'a>>,
}

impl<'a> SourceMap<'a> {
    /// Index `text` (a document that fails to parse gives a map without key lookups).
    pub fn new(text: &'a str) -> Self {
        let tree = DeTable::parse(text).ok().map(|t| t.into_inner());
        Self { text, tree }
    }

    /// 1-based line and column (in characters) of a byte offset.
    pub fn line_col(&self, offset: usize) -> (usize, usize) {
        let offset = offset.min(self.text.len());
        let mut offset = offset;
        while !self.text.is_char_boundary(offset) {
            offset -= 1;
        }
        let before = &self.text[..offset];
        let line = before.matches('\n').count() + 1;
        let line_start = before.rfind('\n').map(|i| i + 1).unwrap_or(0);
        let column = self.text[line_start..offset].chars().count() + 1;
        (line, column)
    }

    /// Span of the key at `path` (the key itself for a table entry, the element for an index).
    pub fn span_of(&self, path: &[PathSeg]) -> Option<Range<usize>> {
        let tree = self.tree.as_ref()?;
        let mut span = None;
        let mut value: Option<&DeValue<'a>> = None;
        let mut table = Some(tree);
        for seg in path {
            match seg {
                PathSeg::Key(k) => {
                    let t = table?;
                    let (key, v) = t.get_key_value(k.as_str())?;
                    span = Some(key.span());
                    value = Some(v.get_ref());
                }
                PathSeg::Index(i) => {
                    let arr = value?.as_array()?;
                    let el = arr.get(*i)?;
                    span = Some(el.span());
                    value = Some(el.get_ref());
                }
            }
            table = value.and_then(|v| v.as_table());
        }
        span
    }

    /// Span of the value at `path`.
    pub fn value_span_of(&self, path: &[PathSeg]) -> Option<Range<usize>> {
        let tree = self.tree.as_ref()?;
        let mut span = None;
        let mut value: Option<&DeValue<'a>> = None;
        let mut table = Some(tree);
        for seg in path {
            match seg {
                PathSeg::Key(k) => {
                    let v = table?.get(k.as_str())?;
                    span = Some(v.span());
                    value = Some(v.get_ref());
                }
                PathSeg::Index(i) => {
                    let el = value?.as_array()?.get(*i)?;
                    span = Some(el.span());
                    value = Some(el.get_ref());
                }
            }
            table = value.and_then(|v| v.as_table());
        }
        span
    }

    fn value_at(&self, path: &[PathSeg]) -> Option<&DeValue<'a>> {
        let tree = self.tree.as_ref()?;
        let mut value: Option<&DeValue<'a>> = None;
        let mut table = Some(tree);
        for seg in path {
            value = match seg {
                PathSeg::Key(k) => Some(table?.get(k.as_str())?.get_ref()),
                PathSeg::Index(i) => Some(value?.as_array()?.get(*i)?.get_ref()),
            };
            table = value.and_then(|v| v.as_table());
        }
        value
    }

    /// The source text of a span, trimmed to one line of at most 60 characters.
    pub fn snippet(&self, span: Range<usize>) -> Option<String> {
        let s = self.text.get(span)?.trim();
        if s.is_empty() || s.starts_with('[') && s.contains('\n') && s.len() > 60 {
            return None;
        }
        let one_line: String = s
            .split('\n')
            .next()
            .unwrap_or("")
            .chars()
            .take(60)
            .collect();
        Some(one_line)
    }

    /// The deepest key path whose key or value span contains `offset`.
    pub fn path_at(&self, offset: usize) -> Vec<PathSeg> {
        let mut path = Vec::new();
        if let Some(tree) = &self.tree {
            walk_table(tree, offset, &mut path);
        }
        path
    }

    /// An issue at `key` (a path like `fluid.tau`) with its line and column from the document.
    pub fn issue(&self, key: &str, value: Option<String>, message: impl Into<String>) -> Issue {
        let segs = parse_path(key);
        let span = self.span_of(&segs).or_else(|| {
            // Fall back to the nearest enclosing key that is in the file.
            (1..segs.len()).rev().find_map(|n| self.span_of(&segs[..n]))
        });
        let (line, column) = match span {
            Some(s) => {
                let (l, c) = self.line_col(s.start);
                (Some(l), Some(c))
            }
            None => (None, None),
        };
        // Prefer the value as written in the file; a table has no value to show.
        let value = match self.value_at(&segs) {
            Some(v) if v.as_table().is_some() => None,
            Some(_) => self
                .value_span_of(&segs)
                .and_then(|s| self.snippet(s))
                .or(value),
            None => value,
        };
        Issue {
            key: key.to_string(),
            line,
            column,
            value,
            message: message.into(),
        }
    }
}

fn contains(span: &Range<usize>, offset: usize) -> bool {
    span.start <= offset && offset < span.end.max(span.start + 1)
}

fn walk_table(t: &DeTable<'_>, offset: usize, path: &mut Vec<PathSeg>) -> bool {
    for (k, v) in t.iter() {
        let in_key = contains(&k.span(), offset);
        let in_val = contains(&v.span(), offset);
        if in_key || in_val {
            path.push(PathSeg::Key(k.get_ref().to_string()));
            if in_val {
                walk_value(v.get_ref(), offset, path);
            }
            return true;
        }
        // Tables from `[header]` sections may have value spans that do not cover their
        // entries: descend anyway.
        if let Some(sub) = v.get_ref().as_table() {
            path.push(PathSeg::Key(k.get_ref().to_string()));
            if walk_table(sub, offset, path) {
                return true;
            }
            path.pop();
        }
        if let Some(arr) = v.get_ref().as_array() {
            path.push(PathSeg::Key(k.get_ref().to_string()));
            for (i, el) in arr.iter().enumerate() {
                if let Some(sub) = el.get_ref().as_table() {
                    path.push(PathSeg::Index(i));
                    if contains(&el.span(), offset) || walk_table(sub, offset, path) {
                        return true;
                    }
                    path.pop();
                }
            }
            path.pop();
        }
    }
    false
}

fn walk_value(v: &DeValue<'_>, offset: usize, path: &mut Vec<PathSeg>) {
    if let Some(t) = v.as_table() {
        walk_table(t, offset, path);
    } else if let Some(arr) = v.as_array() {
        for (i, el) in arr.iter().enumerate() {
            if contains(&el.span(), offset) {
                path.push(PathSeg::Index(i));
                walk_value(el.get_ref(), offset, path);
                return;
            }
        }
    }
}

/// Convert a `toml` deserialization error into an [`Issue`] with line, column and key path.
pub fn issue_from_toml(map: &SourceMap<'_>, err: &toml::de::Error) -> Issue {
    let message = err.message().trim().to_string();
    let span = err.span();
    let mut path = span
        .as_ref()
        .map(|s| map.path_at(s.start))
        .unwrap_or_default();
    // "missing field `x`" points at the enclosing table: name the missing key.
    if let Some(rest) = message.strip_prefix("missing field `") {
        if let Some(end) = rest.find('`') {
            path.push(PathSeg::Key(rest[..end].to_string()));
        }
    }
    // "unknown field `x`" spans the key itself; make sure the path ends with it.
    if let Some(rest) = message.strip_prefix("unknown field `") {
        if let Some(end) = rest.find('`') {
            let k = rest[..end].to_string();
            if path.last() != Some(&PathSeg::Key(k.clone())) {
                path.push(PathSeg::Key(k));
            }
        }
    }
    let key = if path.is_empty() {
        "<document>".to_string()
    } else {
        render_path(&path)
    };
    let (line, column) = match &span {
        Some(s) => {
            let (l, c) = map.line_col(s.start);
            (Some(l), Some(c))
        }
        None => (None, None),
    };
    let value = if message.starts_with("missing field") || message.starts_with("unknown field") {
        None
    } else {
        span.and_then(|s| map.snippet(s))
    };
    Issue {
        key,
        line,
        column,
        value,
        message,
    }
}

/// `[a], [b]` for the names of changed tables.
fn tables(names: &[String]) -> String {
    let v: Vec<String> = names.iter().map(|k| format!("[{k}]")).collect();
    v.join(", ")
}
