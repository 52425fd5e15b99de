//! Reading the placement specs: [`PlacementError`] and the item parsers that `--placement`,
//! `--priority` and the role argument share.

/// A `--placement`, `--priority` or role-argument item that cannot be used, naming the flag, the
/// item and what is allowed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PlacementError {
    /// A core this process may not use.
    #[error(
        "{flag} `{item}`: core {core} is not available on this machine; cores available: {}, or `any` for no pinning",
        list(.available)
    )]
    NoSuchCore {
        /// The flag.
        flag: &'static str,
        /// The item that names the core.
        item: String,
        /// The core.
        core: usize,
        /// The cores this process may use.
        available: Vec<usize>,
    },
    /// An item that cannot be read.
    #[error("{flag} `{item}`: {problem}; expected {allowed}")]
    Invalid {
        /// The flag.
        flag: &'static str,
        /// The item.
        item: String,
        /// What is wrong with it.
        problem: String,
        /// What is allowed.
        allowed: &'static str,
    },
}

impl PlacementError {
    pub(super) fn invalid(flag: &'static str, item: &str, problem: String, allowed: &'static str) -> Self {
        Self::Invalid { flag, item: item.trim().to_string(), problem, allowed }
    }
}

pub(super) fn list(cores: &[usize]) -> String {
    if cores.is_empty() {
        return "none readable".into();
    }
    cores.iter().map(usize::to_string).collect::<Vec<_>>().join(", ")
}

/// The items of a comma-separated spec; an empty spec or an empty item is an error.
pub(super) fn spec_items<'a>(flag: &'static str, spec: &'a str, allowed: &'static str) -> Result<Vec<&'a str>, PlacementError> {
    if spec.trim().is_empty() {
        return Err(PlacementError::invalid(flag, spec, "the spec is empty".into(), allowed));
    }
    let items: Vec<&str> = spec.split(',').collect();
    if items.iter().any(|item| item.trim().is_empty()) {
        return Err(PlacementError::invalid(flag, spec, "an item is empty (two commas in a row, or a trailing comma)".into(), allowed));
    }
    Ok(items)
}

pub(super) fn split_item(item: &str) -> Option<(&str, &str)> {
    let (key, value) = item.split_once('=')?;
    let (key, value) = (key.trim(), value.trim());
    (!key.is_empty() && !value.is_empty()).then_some((key, value))
}

/// `Some(None)` for `any`, `Some(Some(n))` for a core number, `None` otherwise.
pub(super) fn parse_core(value: &str) -> Option<Option<usize>> {
    if value.eq_ignore_ascii_case("any") {
        Some(None)
    } else {
        value.parse().ok().map(Some)
    }
}

pub(super) fn parse_fifo(value: &str) -> Result<u8, String> {
    match value.parse::<u64>() {
        Ok(n @ 1..=99) => Ok(n as u8),
        Ok(n) => Err(format!("SCHED_FIFO priority {n} is outside 1..=99")),
        Err(_) => Err(format!("`{value}` is neither a priority 1..=99 nor normal")),
    }
}

pub(super) fn parse_on_off(value: &str) -> Option<bool> {
    match value.to_ascii_lowercase().as_str() {
        "on" => Some(true),
        "off" => Some(false),
        _ => None,
    }
}
