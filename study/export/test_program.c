/* test_${stem}.c: replay a recorded input sequence through ${stem}_step, compare the
 * outputs with a reference table and time one step. Written by `study export`.
 *
 *   cc -O2 -std=c99 -ffp-contract=off -o test_${stem} test_${stem}.c ${stem}.c -lm
 *   ./test_${stem} inputs.csv [outputs.csv|-] [reference.csv|-] [min_time_s]
 *
 * inputs.csv: one row per control step: y[0..${macro}_NY-1], ref. outputs/reference: xc_next,
 * i_v, aux. '#' lines are comments. Prints "key value" lines; exit 1 if the largest relative
 * deviation max|c - ref|/max|ref| of any signal exceeds 1e-12, 2 on bad input.
 * Timing: the whole sequence is run repeatedly from x0 (at least 11 times and min_time_s,
 * default 0.5 s); the time of one pass over the number of steps is one sample; the median
 * over the passes is printed.
 */
#define _POSIX_C_SOURCE 199309L
#include <float.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "${stem}.h"

#define NXC ${macro}_NXC
#define NY ${macro}_NY
#define NAUX ${macro}_NAUX
#define NIN (NY + 1)
#define NOUT (NXC + 1 + NAUX)
#define TOL 1e-12
#define MIN_REPS 11
#define MAX_REPS 100000
#define LINE_LEN 65536

static const char *out_names[NOUT] = {
  ${out_names}
};

static char line[LINE_LEN];

/* Read a table of ncol numbers per row (commas or blanks between them). */
static double *read_table(const char *path, int ncol, long *nrow) {
  FILE *fh = fopen(path, "r");
  double *data = NULL;
  long cap = 0, n = 0, lineno = 0;
  if (!fh) {
    fprintf(stderr, "error: cannot open %s\n", path);
    return NULL;
  }
  while (fgets(line, LINE_LEN, fh)) {
    char *p = line, *end;
    int j;
    ++lineno;
    while (*p == ' ' || *p == '\t') ++p;
    if (*p == '#' || *p == '\n' || *p == '\r' || *p == '\0') continue;
    if (n == cap) {
      double *grown;
      cap = cap ? 2 * cap : 1024;
      grown = (double *)realloc(data, (size_t)cap * (size_t)ncol * sizeof(double));
      if (!grown) {
        fprintf(stderr, "error: out of memory reading %s\n", path);
        free(data);
        fclose(fh);
        return NULL;
      }
      data = grown;
    }
    for (j = 0; j < ncol; ++j) {
      data[n * ncol + j] = strtod(p, &end);
      if (end == p) {
        fprintf(stderr, "error: %s line %ld: expected %d numbers\n", path, lineno, ncol);
        free(data);
        fclose(fh);
        return NULL;
      }
      p = end;
      while (*p == ' ' || *p == '\t' || *p == ',') ++p;
    }
    if (*p != '\n' && *p != '\r' && *p != '\0') {
      fprintf(stderr, "error: %s line %ld: more than %d numbers\n", path, lineno, ncol);
      free(data);
      fclose(fh);
      return NULL;
    }
    ++n;
  }
  fclose(fh);
  *nrow = n;
  return data;
}

static double now_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (double)t.tv_sec * 1e9 + (double)t.tv_nsec;
}

static int cmp_double(const void *a, const void *b) {
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

static volatile double sink;

/* One timed pass over the whole sequence from x0, ns per step. */
static double timed_pass(const double *in, long n) {
  double xc[NXC], aux[NAUX], u = 0.0, acc = 0.0, t0, t1;
  long k;
  int i;
  for (i = 0; i < NXC; ++i) xc[i] = ${stem}_x0[i];
  t0 = now_ns();
  for (k = 0; k < n; ++k) {
    const double *row = in + k * NIN;
    ${stem}_step(xc, row, row[NY], xc, &u, aux);
    acc += u;
  }
  t1 = now_ns();
  sink = acc + xc[0] + aux[0];
  return (t1 - t0) / (double)n;
}

int main(int argc, char **argv) {
  double *in, *out, *ref = NULL, xc[NXC], min_time = 0.5;
  long n = 0, nref = 0, k;
  int i, j, fail = 0;
  if (argc < 2 || argc > 5) {
    fprintf(stderr, "usage: %s inputs.csv [outputs.csv|-] [reference.csv|-] [min_time_s]\n",
            argv[0]);
    return 2;
  }
  in = read_table(argv[1], NIN, &n);
  if (!in) return 2;
  if (n < 1) {
    fprintf(stderr, "error: %s has no rows\n", argv[1]);
    return 2;
  }
  out = (double *)malloc((size_t)n * NOUT * sizeof(double));
  if (!out) return 2;
  for (i = 0; i < NXC; ++i) xc[i] = ${stem}_x0[i];
  for (k = 0; k < n; ++k) {
    const double *row = in + k * NIN;
    double *o = out + k * NOUT;
    if (${stem}_step(xc, row, row[NY], o, o + NXC, o + NXC + 1) != 0) {
      fprintf(stderr, "error: ${stem}_step failed at step %ld\n", k);
      return 1;
    }
    for (i = 0; i < NXC; ++i) xc[i] = o[i];
  }
  printf("steps %ld\n", n);
  if (argc > 2 && strcmp(argv[2], "-") != 0) {
    FILE *fh = fopen(argv[2], "w");
    if (!fh) {
      fprintf(stderr, "error: cannot write %s\n", argv[2]);
      return 2;
    }
    fprintf(fh, "# ");
    for (j = 0; j < NOUT; ++j) fprintf(fh, "%s%s", out_names[j], j + 1 < NOUT ? "," : "\n");
    for (k = 0; k < n; ++k)
      for (j = 0; j < NOUT; ++j)
        fprintf(fh, "%.17g%s", out[k * NOUT + j], j + 1 < NOUT ? "," : "\n");
    fclose(fh);
  }
  if (argc > 3 && strcmp(argv[3], "-") != 0) {
    double worst = 0.0;
    int jworst = 0;
    ref = read_table(argv[3], NOUT, &nref);
    if (!ref) return 2;
    if (nref != n) {
      fprintf(stderr, "error: %s has %ld rows, inputs have %ld\n", argv[3], nref, n);
      return 2;
    }
    for (j = 0; j < NOUT; ++j) {
      double dmax = 0.0, rmax = 0.0, rel;
      for (k = 0; k < n; ++k) {
        double d = fabs(out[k * NOUT + j] - ref[k * NOUT + j]);
        double r = fabs(ref[k * NOUT + j]);
        if (!(d <= dmax)) dmax = d; /* NaN counts as worst */
        if (r > rmax) rmax = r;
      }
      rel = dmax / (rmax > 1e-300 ? rmax : 1e-300);
      if (!(rel <= worst)) {
        worst = rel;
        jworst = j;
      }
    }
    fail = !(worst <= TOL);
    printf("max_rel_err %.17g\n", worst);
    printf("worst_signal %s\n", out_names[jworst]);
    printf("check %s\n", fail ? "FAIL" : "PASS");
  }
  if (argc > 4) min_time = atof(argv[4]);
  if (min_time > 0.0) {
    double *samples = (double *)malloc((size_t)MAX_REPS * sizeof(double)), total = 0.0;
    long reps = 0;
    if (!samples) return 2;
    timed_pass(in, n); /* warm-up */
    while ((reps < MIN_REPS || total < min_time * 1e9) && reps < MAX_REPS) {
      samples[reps] = timed_pass(in, n);
      total += samples[reps] * (double)n;
      ++reps;
    }
    qsort(samples, (size_t)reps, sizeof(double), cmp_double);
    printf("ns_per_step_median %.6g\n", reps % 2 ? samples[reps / 2]
           : 0.5 * (samples[reps / 2 - 1] + samples[reps / 2]));
    printf("ns_per_step_min %.6g\n", samples[0]);
    printf("timing_reps %ld\n", reps);
    free(samples);
  }
  free(in);
  free(out);
  free(ref);
  return fail;
}
