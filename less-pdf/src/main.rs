//! `less-pdf --reports DIR --out FILE [--title T] [--preamble LINE]...`: the report folder as one PDF.

use std::path::PathBuf;

use clap::Parser;

#[derive(Parser)]
#[command(about = "Render the report folder (<target>.json and figures/) into one PDF")]
struct Args {
    /// The report folder (`<target>.json`, `figures/`).
    #[arg(long)]
    reports: PathBuf,
    /// The PDF to write (atomically).
    #[arg(long)]
    out: PathBuf,
    /// Title on the first page.
    #[arg(long, default_value = "less: reproduction report")]
    title: String,
    /// A paragraph under the title (profile, seeds, commit, wall time); repeat for more.
    #[arg(long = "preamble", value_name = "LINE")]
    preamble: Vec<String>,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let r = less_pdf::render_document(&args.reports, &args.out, &args.title, &args.preamble)?;
    println!(
        "{}: {} sections, {} pages, {} bytes",
        args.out.display(),
        r.sections,
        r.pages,
        r.bytes
    );
    Ok(())
}
