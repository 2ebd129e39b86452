//! `cargo xtask bench conv`: the im2col + matmul convolution against candle's own conv2d, forward and
//! forward + backward, on the shape `shared/notes/measured-here.md` measured (PyTorch 2.15 on this machine:
//! 4.9 ms forward, 10.2 ms forward + backward).

use std::time::Instant;

use anyhow::Result;
use candle_core::{Device, Module, Tensor, Var};
use less_core::nn::conv::{Conv, Im2Col};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn time(reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?; // warm-up
    let mut t = Vec::new();
    for _ in 0..reps {
        let s = Instant::now();
        f()?;
        t.push(s.elapsed().as_secs_f64());
    }
    Ok(median(t))
}

pub fn conv(reps: usize) -> Result<()> {
    let dev = Device::Cpu;
    let (b, c, h, w, o) = (2, 32, 128, 128, 32);
    let flops = 2.0 * (b * h * w * 9 * c * o) as f64;
    let x_nhwc = Var::from_tensor(&Tensor::randn(0f32, 1.0, (b, h, w, c), &dev)?)?;
    let wt = Var::from_tensor(&(Tensor::randn(0f32, 1.0, (9 * c, o), &dev)? * 0.05)?)?;
    let ours = Conv { weight: wt.as_tensor().clone(), bias: None, op: Im2Col { k: 3, stride: 1, pad: 1 } };
    let x_nchw = Var::from_tensor(&Tensor::randn(0f32, 1.0, (b, c, h, w), &dev)?)?;
    let wc = Var::from_tensor(&(Tensor::randn(0f32, 1.0, (o, c, 3, 3), &dev)? * 0.05)?)?;
    let f_ours = time(reps, || {
        ours.forward(x_nhwc.as_tensor())?;
        Ok(())
    })?;
    let fb_ours = time(reps, || {
        let y = ours.forward(x_nhwc.as_tensor())?;
        y.sqr()?.sum_all()?.backward()?;
        Ok(())
    })?;
    let f_candle = time(reps, || {
        x_nchw.as_tensor().conv2d(wc.as_tensor(), 1, 1, 1, 1)?;
        Ok(())
    })?;
    let fb_candle = time(reps, || {
        let y = x_nchw.as_tensor().conv2d(wc.as_tensor(), 1, 1, 1, 1)?;
        y.sqr()?.sum_all()?.backward()?;
        Ok(())
    })?;
    let cols = x_nhwc.as_tensor().apply_op1_no_bwd(&Im2Col { k: 3, stride: 1, pad: 1 })?;
    let t_im2col = time(reps, || {
        x_nhwc.as_tensor().apply_op1_no_bwd(&Im2Col { k: 3, stride: 1, pad: 1 })?;
        Ok(())
    })?;
    let t_mm = time(reps, || {
        cols.matmul(wt.as_tensor())?;
        Ok(())
    })?;
    let t_mm_t = time(reps, || {
        cols.t()?.matmul(&cols.matmul(wt.as_tensor())?)?;
        Ok(())
    })?;
    println!("pieces: im2col {:.1} ms, matmul [{}x{}]x[{}x{o}] {:.1} ms, + weight-gradient matmul {:.1} ms", t_im2col * 1e3, b * h * w, 9 * c, 9 * c, t_mm * 1e3, t_mm_t * 1e3);
    println!("3x3 conv [{b}, {c}, {h}, {w}] -> {o} channels, f32, {} threads, median of {reps}", rayon::current_num_threads());
    let row = |name: &str, f: f64, fb: f64| {
        println!("{name:<28} forward {:>7.1} ms ({:>5.1} GFLOP/s)   forward+backward {:>7.1} ms ({:>5.1} GFLOP/s)", f * 1e3, flops / f / 1e9, fb * 1e3, 3.0 * flops / fb / 1e9)
    };
    row("im2col + matmul (less)", f_ours, fb_ours);
    row("candle conv2d", f_candle, fb_candle);
    println!("speed-up over candle conv2d: forward {:.1}x, forward+backward {:.1}x", f_candle / f_ours, fb_candle / fb_ours);
    println!("vs PyTorch 2.15 CPU as measured in shared/notes (4.9 ms / 10.2 ms): {:.1}x / {:.1}x slower", f_ours / 4.9e-3, fb_ours / 10.2e-3);
    Ok(())
}
