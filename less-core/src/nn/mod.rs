//! Neural-network building blocks on candle (paper Sec. 3.5 trains a segmentation backbone; supplement S.1
//! its settings). Only ops whose gradients were checked against finite differences are used.

pub mod conv;
