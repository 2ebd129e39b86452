//! Every `reproduce` target in one registry: its name, the runner that writes its report, whether `all` runs
//! it and whether `--seeds` applies to it. `main` dispatches through it; nothing else lists targets.

use anyhow::Result;

use crate::ctx::Ctx;
use crate::{annotation, clicks, compare, curve, fig2, policies, table1, table4, table7};

/// One reproduce target.
pub struct Target {
    pub name: &'static str,
    /// Writes the target's report into `ctx.out`.
    pub run: fn(&Ctx) -> Result<()>,
    /// Run by `reproduce all`.
    pub in_all: bool,
    /// Its seeds come from its experiment file alone (`seeds = N`), so `--seeds` is refused for it.
    pub file_seeded: bool,
}

const fn paper(name: &'static str, run: fn(&Ctx) -> Result<()>) -> Target {
    Target { name, run, in_all: true, file_seeded: false }
}

/// The targets in the order `all` runs them. `curve` and `recipe` train 18 and 27 rows for hours on the
/// default profile: they join `all` when their default runs are committed.
pub const TARGETS: &[Target] = &[
    paper("table1", table1::run),
    paper("fig2", fig2::run),
    paper("table2", |c| compare::run(c, "table2")),
    paper("table3", |c| compare::run(c, "table3")),
    paper("table4", table4::run),
    paper("table5", annotation::table5),
    paper("table6", policies::table6),
    paper("table7", |c| table7::run(c, "table7")),
    paper("tableS1", |c| compare::run(c, "tableS1")),
    paper("tableS2", |c| annotation::per_class(c, "tableS2")),
    paper("tableS3", |c| annotation::per_class(c, "tableS3")),
    paper("tableS4", |c| table7::run(c, "tableS4")),
    paper("noise", policies::noise),
    paper("clicks", clicks::run),
    Target { name: "curve", run: |c| curve::run(c, &curve::CURVE), in_all: false, file_seeded: true },
    Target { name: "recipe", run: |c| curve::run(c, &curve::RECIPE), in_all: false, file_seeded: true },
];

/// The target named `name`.
pub fn find(name: &str) -> Option<&'static Target> {
    TARGETS.iter().find(|t| t.name == name)
}

/// Every target's name, then `all`.
pub fn names() -> String {
    TARGETS.iter().map(|t| t.name).chain(std::iter::once("all")).collect::<Vec<_>>().join(", ")
}
