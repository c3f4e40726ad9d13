//! Build script: compiles generated tables into the crate (see src/geomag/coeffs.rs).
//!
//! - `igrf14_coeffs.rs`: the official IGRF-14 coefficient table `data/igrf14coeffs.txt` (at the
//!   repository root), parsed and checked here and written as `const` arrays, so the numbers are
//!   never retyped.
//! - `schmidt_factors.rs`: the constant factors of the Schmidt semi-normalised Legendre
//!   recursion up to the model's degree (square roots cannot be taken in a `const fn`).
//!
//! A missing or malformed table stops the build with a message naming the file and line.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The IGRF-14 maximum degree; the table must contain every (n, m) up to it.
const MAX_DEGREE: usize = 13;
/// Coefficient slots, indexed by `n (n + 1) / 2 + m` for n = 0..=13 (slot 0 unused).
const SLOTS: usize = (MAX_DEGREE + 1) * (MAX_DEGREE + 2) / 2;

fn main() {
    if let Err(message) = run() {
        eprintln!("error: adsim-core build script: {message}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), String> {
    let manifest_dir = env_path("CARGO_MANIFEST_DIR")?;
    let out_dir = env_path("OUT_DIR")?;
    let table_path = manifest_dir.join("../../data/igrf14coeffs.txt");
    println!("cargo::rerun-if-changed=build.rs");
    println!("cargo::rerun-if-changed={}", table_path.display());

    let text = std::fs::read_to_string(&table_path).map_err(|e| {
        format!(
            "cannot read the IGRF-14 coefficient table {}: {e}. It ships in the repository's \
             data/ folder (see data/README.md); adsim-core must be built from inside the repository.",
            table_path.display()
        )
    })?;
    let table = parse_igrf_table(&text).map_err(|e| format!("{}: {e}", table_path.display()))?;
    write(&out_dir.join("igrf14_coeffs.rs"), &render_igrf(&table))?;
    write(&out_dir.join("schmidt_factors.rs"), &render_schmidt())?;
    Ok(())
}

fn env_path(name: &str) -> Result<PathBuf, String> {
    std::env::var_os(name)
        .map(PathBuf::from)
        .ok_or_else(|| format!("environment variable {name} is not set (not run by cargo?)"))
}

fn write(path: &Path, contents: &str) -> Result<(), String> {
    std::fs::write(path, contents).map_err(|e| format!("cannot write {}: {e}", path.display()))
}

struct IgrfTable {
    /// Model epochs (decimal years), 5 years apart.
    epochs: Vec<f64>,
    /// `g[epoch][slot]`, `h[epoch][slot]` in nT.
    g: Vec<[f64; SLOTS]>,
    h: Vec<[f64; SLOTS]>,
    /// Secular variation after the last epoch, nT/yr.
    sv_g: [f64; SLOTS],
    sv_h: [f64; SLOTS],
    /// The header comment lines, quoted into the generated file.
    header: Vec<String>,
}

fn slot(n: usize, m: usize) -> usize {
    n * (n + 1) / 2 + m
}

fn parse_igrf_table(text: &str) -> Result<IgrfTable, String> {
    let mut epochs: Option<Vec<f64>> = None;
    let mut header = Vec::new();
    let mut g: Vec<[f64; SLOTS]> = Vec::new();
    let mut h: Vec<[f64; SLOTS]> = Vec::new();
    let mut sv_g = [0.0; SLOTS];
    let mut sv_h = [0.0; SLOTS];
    let mut seen_g = [false; SLOTS];
    let mut seen_h = [false; SLOTS];

    for (index, line) in text.lines().enumerate() {
        let line_no = index + 1;
        let trimmed = line.trim();
        if trimmed.is_empty() {
            continue;
        }
        if let Some(comment) = trimmed.strip_prefix('#') {
            header.push(comment.trim().to_string());
            continue;
        }
        let fields: Vec<&str> = trimmed.split_whitespace().collect();
        match fields[0] {
            "c/s" => continue,
            "g/h" => {
                // `g/h n m 1900.0 1905.0 ... 2025.0 2025-30`
                if fields.len() < 5 || fields[1] != "n" || fields[2] != "m" {
                    return Err(format!("line {line_no}: malformed column header"));
                }
                let last = fields.len() - 1;
                let mut list = Vec::new();
                for f in &fields[3..last] {
                    let year: f64 = f
                        .parse()
                        .map_err(|_| format!("line {line_no}: epoch {f:?} is not a number"))?;
                    list.push(year);
                }
                if !fields[last].contains('-') {
                    return Err(format!(
                        "line {line_no}: last column {:?} should be the secular variation (e.g. 2025-30)",
                        fields[last]
                    ));
                }
                for pair in list.windows(2) {
                    if pair[1] - pair[0] != 5.0 {
                        return Err(format!(
                            "line {line_no}: epochs {} and {} are not 5 years apart",
                            pair[0], pair[1]
                        ));
                    }
                }
                g = vec![[0.0; SLOTS]; list.len()];
                h = vec![[0.0; SLOTS]; list.len()];
                epochs = Some(list);
            }
            kind @ ("g" | "h") => {
                let Some(epochs) = &epochs else {
                    return Err(format!(
                        "line {line_no}: data row before the `g/h n m` header"
                    ));
                };
                let expected = 3 + epochs.len() + 1;
                if fields.len() != expected {
                    return Err(format!(
                        "line {line_no}: {} fields, expected {expected} (g/h, n, m, {} epochs, SV)",
                        fields.len(),
                        epochs.len()
                    ));
                }
                let n: usize = fields[1].parse().map_err(|_| {
                    format!("line {line_no}: degree {:?} is not an integer", fields[1])
                })?;
                let m: usize = fields[2].parse().map_err(|_| {
                    format!("line {line_no}: order {:?} is not an integer", fields[2])
                })?;
                if n == 0 || n > MAX_DEGREE || m > n || (kind == "h" && m == 0) {
                    return Err(format!(
                        "line {line_no}: invalid degree/order {kind} {n} {m}"
                    ));
                }
                let k = slot(n, m);
                let seen = if kind == "g" {
                    &mut seen_g
                } else {
                    &mut seen_h
                };
                if seen[k] {
                    return Err(format!(
                        "line {line_no}: duplicate coefficient {kind} {n} {m}"
                    ));
                }
                seen[k] = true;
                let mut values = Vec::with_capacity(expected - 3);
                for f in &fields[3..] {
                    let v: f64 = f
                        .parse()
                        .map_err(|_| format!("line {line_no}: value {f:?} is not a number"))?;
                    if !v.is_finite() {
                        return Err(format!("line {line_no}: value {f:?} is not finite"));
                    }
                    values.push(v);
                }
                let (target, sv) = if kind == "g" {
                    (&mut g, &mut sv_g)
                } else {
                    (&mut h, &mut sv_h)
                };
                for (e, v) in values[..epochs.len()].iter().enumerate() {
                    target[e][k] = *v;
                }
                sv[k] = values[epochs.len()];
            }
            other => return Err(format!("line {line_no}: unexpected row type {other:?}")),
        }
    }

    let epochs = epochs.ok_or("no `g/h n m` column header line")?;
    for n in 1..=MAX_DEGREE {
        for m in 0..=n {
            if !seen_g[slot(n, m)] {
                return Err(format!("coefficient g {n} {m} is missing"));
            }
            if m > 0 && !seen_h[slot(n, m)] {
                return Err(format!("coefficient h {n} {m} is missing"));
            }
        }
    }
    Ok(IgrfTable {
        epochs,
        g,
        h,
        sv_g,
        sv_h,
        header,
    })
}

fn render_array(out: &mut String, values: &[f64]) {
    out.push('[');
    for (i, v) in values.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        // `{:?}` prints the shortest decimal that round-trips, and always a `.`.
        let _ = write!(out, "{v:?}");
    }
    out.push(']');
}

fn render_igrf(t: &IgrfTable) -> String {
    let mut out = String::new();
    out.push_str(
        "// Generated by crates/adsim-core/build.rs from data/igrf14coeffs.txt. Do not edit.\n",
    );
    for line in &t.header {
        let _ = writeln!(out, "// {line}");
    }
    let _ = writeln!(out, "/// Maximum degree of the model.");
    let _ = writeln!(out, "pub const MAX_DEGREE: usize = {MAX_DEGREE};");
    let _ = writeln!(
        out,
        "/// Coefficient slots: index `n (n + 1) / 2 + m`, slot 0 unused."
    );
    let _ = writeln!(out, "pub const SLOTS: usize = {SLOTS};");
    let _ = writeln!(
        out,
        "/// Number of model epochs (main-field models), 5 years apart."
    );
    let _ = writeln!(out, "pub const EPOCH_COUNT: usize = {};", t.epochs.len());
    let _ = writeln!(
        out,
        "/// The model epochs, decimal years (January 1, 00:00 UTC)."
    );
    out.push_str("pub const EPOCHS: [f64; EPOCH_COUNT] = ");
    render_array(&mut out, &t.epochs);
    out.push_str(";\n");
    for (name, doc, rows) in [("G", "g_n^m", &t.g), ("H", "h_n^m", &t.h)] {
        let _ = writeln!(out, "/// Gauss coefficients {doc} (nT), `[epoch][slot]`.");
        let _ = writeln!(out, "pub static {name}: [[f64; SLOTS]; EPOCH_COUNT] = [");
        for row in rows.iter() {
            out.push_str("    ");
            render_array(&mut out, row);
            out.push_str(",\n");
        }
        out.push_str("];\n");
    }
    for (name, doc, row) in [("SV_G", "g_n^m", &t.sv_g), ("SV_H", "h_n^m", &t.sv_h)] {
        let _ = writeln!(
            out,
            "/// Secular variation of {doc} after the last epoch (nT/yr), by slot."
        );
        let _ = write!(out, "pub const {name}: [f64; SLOTS] = ");
        render_array(&mut out, row);
        out.push_str(";\n");
    }
    out
}

/// Factors of the recursions of docs/geomag.md §1.2, by slot `n (n + 1) / 2 + m`:
/// - `SECTORAL[n] = sqrt(1 − 1/(2n))` for n ≥ 2 (1 for n ≤ 1),
/// - `ALONG_N_A[k] = (2n − 1) / sqrt(n² − m²)`, `ALONG_N_B[k] = sqrt((n − 1)² − m²) / sqrt(n² − m²)`
///   for n > m (0 elsewhere).
fn render_schmidt() -> String {
    let mut sectoral = [1.0; MAX_DEGREE + 1];
    for (n, s) in sectoral.iter_mut().enumerate().skip(2) {
        *s = (1.0 - 1.0 / (2.0 * n as f64)).sqrt();
    }
    let mut a = [0.0; SLOTS];
    let mut b = [0.0; SLOTS];
    for n in 1..=MAX_DEGREE {
        for m in 0..n {
            let (nf, mf) = (n as f64, m as f64);
            let denom = (nf * nf - mf * mf).sqrt();
            a[slot(n, m)] = (2.0 * nf - 1.0) / denom;
            b[slot(n, m)] = ((nf - 1.0) * (nf - 1.0) - mf * mf).sqrt() / denom;
        }
    }
    let mut out = String::new();
    out.push_str("// Generated by crates/adsim-core/build.rs. Do not edit.\n");
    let _ = writeln!(out, "/// `sqrt(1 − 1/(2n))` for n ≥ 2, 1 for n = 0, 1.");
    out.push_str("pub const SECTORAL: [f64; MAX_DEGREE + 1] = ");
    render_array(&mut out, &sectoral);
    out.push_str(";\n");
    let _ = writeln!(out, "/// `(2n − 1) / sqrt(n² − m²)` for n > m, by slot.");
    out.push_str("pub const ALONG_N_A: [f64; SLOTS] = ");
    render_array(&mut out, &a);
    out.push_str(";\n");
    let _ = writeln!(
        out,
        "/// `sqrt((n − 1)² − m²) / sqrt(n² − m²)` for n > m, by slot."
    );
    out.push_str("pub const ALONG_N_B: [f64; SLOTS] = ");
    render_array(&mut out, &b);
    out.push_str(";\n");
    out
}
