//! What every ntm binary shares at its edge: flag validation errors, logging, and the
//! one way an error and its causes are written out.

/// A flag value that cannot be used.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("--{flag}: {detail}")]
pub struct InvalidArg {
    /// The flag.
    pub flag: &'static str,
    /// Why.
    pub detail: String,
}

/// `v` if it is a finite positive number, else an [`InvalidArg`] for `flag`.
pub fn positive(flag: &'static str, v: f64) -> Result<f64, InvalidArg> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(InvalidArg { flag, detail: format!("{v} is not a positive number") })
    }
}

/// Logs to stderr, filtered by `RUST_LOG` (default: info, Zenoh's own at warn), in colour
/// only when stderr is a terminal: a log written to a file, a pipe or a container's log
/// keeps its fields as `key=value`, for grep.
pub fn init_logging() {
    use std::io::IsTerminal;
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info,zenoh=warn".into()),
        )
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr)
        .init();
}

/// `e` and its causes, `: `-separated, as anyhow's `{:#}` prints them: for logs, and for
/// the details a server sends its clients (which cannot walk `source()` over the wire).
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        text.push_str(": ");
        text.push_str(&c.to_string());
        cause = c.source();
    }
    text
}
