//! The one font every chart draws with (DejaVu Sans, embedded), registered with plotters once, so charts need no
//! system fonts.

use std::sync::Once;

use plotters::style::{register_font, FontStyle};

/// The family name every chart in this crate asks plotters for.
pub const FONT_FAMILY: &str = "sans-serif";

/// DejaVu Sans (Bitstream Vera licence, see `assets/DejaVu-LICENSE.txt`), embedded so charts render
/// the same on a machine with no system fonts (CI containers, the GPU boxes).
pub(crate) static DEJAVU_SANS: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

static REGISTER: Once = Once::new();

/// Registers the embedded font with plotters' global font table. Idempotent and cheap after the
/// first call; every drawing function here calls it, so callers only need it if they draw with
/// plotters themselves.
pub fn register_fonts() {
    REGISTER.call_once(|| {
        // plotters' own defaults (axis labels, legends) ask for "sans-serif"; "serif" and
        // "monospace" are aliased too so a stray request for them fails neither silently nor loudly.
        for family in [FONT_FAMILY, "serif", "monospace"] {
            // The bytes are a known-good TTF checked into the repo; a parse failure is a build defect.
            if register_font(family, FontStyle::Normal, DEJAVU_SANS).is_err() {
                panic!("embedded DejaVuSans.ttf failed to parse");
            }
        }
    });
}
