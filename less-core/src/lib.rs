//! less: the LESS pipeline (Liu et al., "LESS: Label-Efficient Semantic Segmentation for LiDAR Point Clouds",
//! ECCV 2022) as plain-data stages. See ARCHITECTURE.md for the map.

pub mod active;
pub mod annotate;
pub mod campaign;
pub mod checkpoint;
pub mod classes;
pub mod dataset;
pub mod distill;
pub mod eval;
pub mod experiment;
pub mod fuse;
pub mod geometric;
pub mod inloop;
pub mod labels;
pub mod learning;
pub mod nn;
pub mod presegment;
pub mod rows;
pub mod runs;
pub mod scan;
pub mod settings;
pub mod sim;
pub mod stats;
pub mod sweep;
pub mod train;
pub mod verdict;

pub use classes::LabelSpace;
pub use scan::Scan;
