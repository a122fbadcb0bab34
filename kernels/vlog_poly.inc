  // (body shared by vec_avx512.inc / vec_avx2.inc's vlog: m = mantissa - 1, e = exponent)
  const V z = vmul(m, m);
  V y = vset1(7.0376836292e-2f);
  y = vfma(y, m, vset1(-1.1514610310e-1f));
  y = vfma(y, m, vset1(1.1676998740e-1f));
  y = vfma(y, m, vset1(-1.2420140846e-1f));
  y = vfma(y, m, vset1(1.4249322787e-1f));
  y = vfma(y, m, vset1(-1.6668057665e-1f));
  y = vfma(y, m, vset1(2.0000714765e-1f));
  y = vfma(y, m, vset1(-2.4999993993e-1f));
  y = vfma(y, m, vset1(3.3333331174e-1f));
  y = vmul(vmul(y, m), z);
  y = vfma(e, vset1(-2.12194440e-4f), y);
  y = vfnma(vset1(0.5f), z, y);
  return vfma(e, vset1(0.693359375f), vadd(m, y));
