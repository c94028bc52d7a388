
 * HEOL: u = u*(t) + du, du = -(F + K dy) / alpha(t) per homeostat loop. The nominal
 * trajectory (y*, u*, alpha from the flat maps) is tabulated for samples 0..${n_samples}
 * (${rows}, ${bytes} bytes of constants); after the last one the last row holds.
${which}
 *
