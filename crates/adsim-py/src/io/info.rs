//! `adsim.info`: the summary of a run file, the library's run job behind `adsim info`.

use adsim_io::engine::info::{InfoError, InfoOptions, summarize};
use pyo3::intern;
use pyo3::prelude::*;

use super::replay::run_path;
use crate::detach::Detach;
use crate::error::{BindError, Exc};

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(info, m)?)?;
    Ok(())
}

/// What a run file holds, as ``adsim info --format json`` prints it.
///
/// Parameters
/// ----------
/// run : Run or path
///     The run file.
/// receive_jitter : float, optional
///     Host receive jitter, s: a silence longer than a channel's sample period plus this is a
///     gap (default 0.1). ``/log`` and the bytes sent to the devices have no period: their
///     ``gap_limit_s`` is None and they have no gaps.
/// max_gaps : int, optional
///     Gaps listed per channel in ``largest_gaps``, the largest first (default 5).
///
/// Returns
/// -------
/// dict
///     ``file``, ``bytes``, ``messages``, ``start_log_time_ns``, ``end_log_time_ns``,
///     ``duration_s``; ``channels``: a list of dicts with ``topic``, ``schema``,
///     ``messages``, ``bad_messages``, ``first_log_time_ns``, ``last_log_time_ns``,
///     ``rate_hz`` (None with fewer than two messages), ``gaps`` (count), ``gap_limit_s``,
///     ``largest_gaps`` (``log_time_ns``, ``length_s``); ``decode_errors``: ``name``,
///     ``kind``, ``count`` from ``/log``; ``read_errors``: messages that could not be read;
///     ``truncated``: how the file ended if it was cut, else None.
///
/// Raises
/// ------
/// FileNotFoundError, OSError
///     The file cannot be opened.
/// RunFileError
///     Not an MCAP file.
/// ValueError
///     A negative or non-finite ``receive_jitter``.
#[pyfunction]
#[pyo3(signature = (run, *, receive_jitter = 0.1, max_gaps = 5))]
fn info<'py>(
    py: Python<'py>,
    run: &Bound<'py, PyAny>,
    receive_jitter: f64,
    max_gaps: usize,
) -> PyResult<Bound<'py, PyAny>> {
    let path = run_path(run)?;
    let options = InfoOptions {
        receive_jitter_s: receive_jitter,
    };
    let text = py.detached(|| {
        let s = summarize(&path, &options).map_err(|e| match e {
            InfoError::Open { source, .. } => BindError::from(source),
            InfoError::InvalidJitter(v) => BindError::value(format!(
                "receive_jitter: must be a finite number of seconds >= 0, got {v}"
            )),
            other => BindError::adsim(Exc::RunFile, other),
        })?;
        let mut v = s.to_json(max_gaps);
        v["read_errors"] = serde_json::json!(s.read_errors);
        Ok(v.to_string())
    })?;
    py.import(intern!(py, "json"))?
        .call_method1(intern!(py, "loads"), (text,))
}
