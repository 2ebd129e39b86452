//! Results into files: typed result tables and reports (markdown, CSV, JSON) and charts (PNG, SVG).
//!
//! Plain data in, files out: nothing here knows about point clouds or models, so every other crate
//! can hand over numbers without pulling in its own formatting code.

pub mod aggregate;
mod chart;
mod error;
mod font;
mod fsutil;
pub mod pdf;
mod table;
mod views;

pub use chart::{bar_chart, bev_image, legend_image, line_chart, BarChart, LineChart, BAR_CHART_SIZE};
pub use error::ReportError;
pub use font::{register_fonts, FONT_FAMILY};
pub use table::{Claim, Column, Figure, Report, Table, Values};
pub use views::{closeup_views, range_image};

/// Report targets in the order of the paper (the front page and the PDF use it; other targets follow, by
/// name).
pub const ORDER: &[&str] = &[
    "table1", "fig2", "table2", "table3", "tableS1", "table4", "table5", "tableS2", "tableS3", "table6", "table7",
    "tableS4", "noise", "clicks",
];
