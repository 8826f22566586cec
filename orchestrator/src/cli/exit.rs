//! The orchestrator's exit codes: one per kind of end, so a script can tell a refused file from a
//! failed run from a damaged record (the table is in `docs/exit-codes.md`).

/// How the process ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Code {
    /// Anything else that went wrong (zenoh, a file system, an agent that cannot be reached).
    Other = 1,
    /// A file, a flag's value or a protocol refused before anything moved (clap's own usage
    /// errors are 2).
    BadInput = 3,
    /// The run ended and failed.
    RunFailed = 4,
    /// The run was aborted (an operator, an e-stop, a freeze, a deadline).
    RunAborted = 5,
    /// A record does not verify (its chain, its signature, its snapshot).
    RecordDamaged = 6,
    /// The run completed on hardware, and nothing verified its success.
    Unverified = 7,
}

/// An end with its code (carried inside an `anyhow::Error` to `main`).
#[derive(Debug, thiserror::Error)]
#[error("{why}")]
pub(crate) struct Ended {
    pub(crate) code: Code,
    pub(crate) why: String,
}

/// An error that ends the process with `code`.
pub(crate) fn ended(code: Code, why: impl Into<String>) -> anyhow::Error {
    Ended {
        code,
        why: why.into(),
    }
    .into()
}

/// The exit code of an error: its own, or bad input for a refused file, name or protocol.
pub(crate) fn code_of(e: &anyhow::Error) -> u8 {
    if let Some(x) = e.chain().find_map(|c| c.downcast_ref::<Ended>()) {
        return x.code as u8;
    }
    let bad_input = e.chain().any(|c| {
        c.is::<tasks::ConfigError>()
            || c.is::<tasks::name::NameError>()
            || c.is::<orchestrator::plan::ProtocolError>()
    });
    if bad_input {
        Code::BadInput as u8
    } else {
        Code::Other as u8
    }
}

/// The end of a run that did not succeed, with its code.
pub(crate) fn of_summary(s: &orchestrator::exec::Summary) -> anyhow::Error {
    use orchestrator::scheduler::Outcome;
    let code = match s.outcome {
        Outcome::Unverified => Code::Unverified,
        Outcome::Aborted(_) => Code::RunAborted,
        _ => Code::RunFailed,
    };
    ended(code, not_success(s))
}

/// Why a run's exit status is not success.
pub(crate) fn not_success(s: &orchestrator::exec::Summary) -> &'static str {
    match s.outcome {
        orchestrator::scheduler::Outcome::Unverified => "the run completed but is unverified",
        orchestrator::scheduler::Outcome::Aborted(_) => "the run was aborted",
        _ => "the run failed",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_kind_of_end_has_its_own_code() {
        assert_eq!(code_of(&ended(Code::RunAborted, "x")), 5);
        assert_eq!(
            code_of(&ended(Code::RecordDamaged, "x").context("verify")),
            6
        );
        assert_eq!(code_of(&anyhow::anyhow!("zenoh: gone")), 1);
        let bad = tasks::name::check("hand", "a*b").unwrap_err();
        assert_eq!(code_of(&anyhow::Error::from(bad).context("loading")), 3);
    }
}
