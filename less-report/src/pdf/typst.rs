//! The typst compiler, as the prebuilt wheel that PyPI publishes (`typst`, Python bindings of typst 0.15),
//! installed once into a virtual environment under the cache folder and driven through a short Python
//! script. Building typst from crates.io instead costs about 12 minutes on 2 cores, more than everything
//! else a first run does; the wheel installs in seconds and compiles the same markup with the same layout
//! engine.
//!
//! The install is pinned by version and by the SHA-256 of every platform's wheel (`--require-hashes`), and
//! only wheels are accepted (`--only-binary`): an sdist would build typst from source after all.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use crate::ReportError;

/// The typst release of the wheel (its markup and layout are typst 0.15's).
pub const TYPST_VERSION: &str = "0.15.2";

/// `typst==0.15.2` with the SHA-256 of each of its wheels on PyPI (manylinux x86_64 and aarch64, musllinux
/// x86_64, macOS x86_64 and arm64, Windows x86_64); pip refuses any other file.
const REQUIREMENTS: &str = "typst==0.15.2 \\
    --hash=sha256:99fe0916980cab453e60332125e133c737bf3b76efd325b60d055c551e5887a1 \\
    --hash=sha256:11c6f06b47dd0e3448720d120ab79dd488b83a5c525f66133f8ebc6f909404b1 \\
    --hash=sha256:8494e91a3d704baeff99257738c63f77ed49a5232fcfe3f8f813b9b3209a996e \\
    --hash=sha256:d6d8a9c7700202fdd8488ffbcbe959d3f730590905bfbbfdcbb781e1c403e923 \\
    --hash=sha256:19d77c2eb4c423f2517f585ce7876bd4fc96d9c2355985c7b1e0943c1b3c4541 \\
    --hash=sha256:98b69d80bf15ce36528b89e68a83a5af130071865f0bf96e24c118fa114592ec
";

/// DejaVu Sans, the font the charts were drawn with (their SVGs ask for "sans-serif", which typst resolves
/// to the document's font), and its bold face (same release, 2.37, same licence:
/// `assets/DejaVu-LICENSE.txt`) for headings, table headers and verdicts. Only these two are given to
/// typst (no system fonts, none of the wheel's own), so the PDF is the same on every machine.
static FONTS: [(&str, &[u8]); 2] = [
    ("DejaVuSans.ttf", crate::font::DEJAVU_SANS),
    ("DejaVuSans-Bold.ttf", include_bytes!("../../assets/DejaVuSans-Bold.ttf")),
];

/// The family name typst knows the fonts by.
pub(crate) const FONT_FAMILY: &str = "DejaVu Sans";

/// Marker written last by [`Typst::install`]: its presence means the environment is complete.
const READY: &str = "ready";

/// Compiles the main file (inside the report folder, the root that figure paths resolve against) with only
/// the given font folder, writes the PDF and prints the page count. A typst error exits with status 3 and
/// typst's diagnostic (each error with `┌─ FILE:LINE:COLUMN`) on stderr.
const SCRIPT: &str = r#"
import sys
import typst
root, fonts, main, out = sys.argv[1:5]
fonts = typst.Fonts(include_system_fonts=False, include_embedded_fonts=False, font_paths=[fonts])
compiler = typst.Compiler(input=main, root=root, font_paths=fonts, ignore_system_fonts=True)
try:
    pdf = compiler.compile(format="pdf")
    pages = compiler.query("<less-page-count>", field="value", one=True)
except typst.TypstError as e:
    sys.stderr.write(e.diagnostic or e.message)
    sys.exit(3)
with open(out, "wb") as f:
    f.write(pdf)
print(pages)
"#;

/// A usable typst: a virtual environment with the pinned wheel, and the font folder.
#[derive(Debug, Clone)]
pub struct Typst {
    python: PathBuf,
    fonts: PathBuf,
}

/// What one compilation gave.
#[derive(Debug)]
pub(crate) enum Compiled {
    /// The PDF is at the `scratch` path given to [`Typst::compile`].
    Pdf { pages: usize },
    /// typst's own diagnostic text (errors with their file, line and column).
    Failed(String),
}

impl Typst {
    /// The environment under `cache` (`<cache>/typst-<version>/`), installed on first use with the machine's
    /// `python3` (Python 3.9 or newer) and pip from PyPI, about 35 MB. A second process waits for the first
    /// (a folder lock); an install cut short is redone.
    pub fn install(cache: &Path) -> Result<Typst, ReportError> {
        let dir = cache.join(format!("typst-{TYPST_VERSION}"));
        std::fs::create_dir_all(&dir).map_err(|e| ReportError::io(&dir, e))?;
        let dir = std::path::absolute(&dir).map_err(|e| ReportError::io(&dir, e))?;
        let lock = less_core::runs::FolderLock::wait(&dir, "the typst environment")
            .map_err(|e| ReportError::typst_setup(&dir, e.to_string()))?;
        let venv = dir.join("venv");
        let python =
            if cfg!(windows) { venv.join("Scripts").join("python.exe") } else { venv.join("bin").join("python") };
        let fonts = dir.join("fonts");
        if !(dir.join(READY).is_file() && python.is_file()) {
            setup(&dir, &venv, &python, &fonts)?;
        }
        drop(lock);
        Ok(Typst { python, fonts })
    }

    /// Compiles `markup` with `root` as the folder that relative paths (figures) resolve against; the PDF
    /// is left at `scratch`. The markup is written into `root` for the time of the compilation (typst
    /// reads its main file from disk), under a name of this process, and removed after.
    pub(crate) fn compile(&self, markup: &str, root: &Path, scratch: &Path) -> Result<Compiled, ReportError> {
        let root = std::path::absolute(root).map_err(|e| ReportError::io(root, e))?;
        let scratch = &std::path::absolute(scratch).map_err(|e| ReportError::io(scratch, e))?;
        let main = root.join(format!(".less-report.{}.typ", std::process::id()));
        std::fs::write(&main, markup).map_err(|e| ReportError::io(&main, e))?;
        // typst names files in its diagnostics relative to the working folder: the root, so that a figure
        // is named by the path the markup gave it.
        let out = Command::new(&self.python)
            .arg("-c")
            .arg(SCRIPT)
            .arg(&root)
            .arg(&self.fonts)
            .arg(&main)
            .arg(scratch)
            .current_dir(&root)
            .stdin(Stdio::null())
            .output();
        let _ = std::fs::remove_file(&main);
        let out = out.map_err(|e| ReportError::io(&self.python, e))?;
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        if out.status.code() == Some(3) {
            let _ = std::fs::remove_file(scratch);
            return Ok(Compiled::Failed(stderr));
        }
        if !out.status.success() {
            let _ = std::fs::remove_file(scratch);
            return Err(ReportError::typst_setup(
                &self.python,
                format!("the typst script failed ({}): {}", out.status, stderr.trim()),
            ));
        }
        let stdout = String::from_utf8_lossy(&out.stdout);
        match stdout.trim().parse::<usize>() {
            Ok(pages) => Ok(Compiled::Pdf { pages }),
            Err(_) => {
                let _ = std::fs::remove_file(scratch);
                Err(ReportError::typst_setup(
                    &self.python,
                    format!("the typst script printed no page count: {stdout:?}"),
                ))
            }
        }
    }
}

/// Creates the virtual environment, installs the pinned wheel and writes the fonts, then the marker.
fn setup(dir: &Path, venv: &Path, python: &Path, fonts: &Path) -> Result<(), ReportError> {
    let _ = std::fs::remove_file(dir.join(READY));
    if venv.exists() {
        std::fs::remove_dir_all(venv).map_err(|e| ReportError::io(venv, e))?;
    }
    eprintln!("report.pdf: installing typst {TYPST_VERSION} from PyPI into {} (once)", dir.display());
    let system_python = if cfg!(windows) { "python" } else { "python3" };
    run(Command::new(system_python).arg("-m").arg("venv").arg(venv), dir, &format!("`{system_python} -m venv` (Python 3.9 or newer with its venv module is needed; on Debian and Ubuntu: package python3-venv)"))?;
    let req = dir.join("requirements.txt");
    std::fs::write(&req, REQUIREMENTS).map_err(|e| ReportError::io(&req, e))?;
    run(
        Command::new(python)
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--no-input",
                "--disable-pip-version-check",
                "--only-binary=:all:",
                "--require-hashes",
                "-r",
            ])
            .arg(&req),
        dir,
        "pip install of the typst wheel",
    )?;
    std::fs::create_dir_all(fonts).map_err(|e| ReportError::io(fonts, e))?;
    for (name, bytes) in FONTS {
        let path = fonts.join(name);
        std::fs::write(&path, bytes).map_err(|e| ReportError::io(&path, e))?;
    }
    let ready = dir.join(READY);
    std::fs::write(&ready, TYPST_VERSION).map_err(|e| ReportError::io(&ready, e))
}

/// Runs a setup step; a failure names the step and carries what it printed.
fn run(cmd: &mut Command, dir: &Path, what: &str) -> Result<(), ReportError> {
    let out = cmd.stdin(Stdio::null()).output().map_err(|e| ReportError::typst_setup(dir, format!("{what}: {e}")))?;
    if out.status.success() {
        return Ok(());
    }
    let mut text = String::from_utf8_lossy(&out.stderr).into_owned();
    text.push_str(&String::from_utf8_lossy(&out.stdout));
    let tail: Vec<&str> = text.trim().lines().rev().take(12).collect();
    let tail: Vec<&str> = tail.into_iter().rev().collect();
    Err(ReportError::typst_setup(dir, format!("{what} failed ({}):\n{}", out.status, tail.join("\n"))))
}
