/* timer_floor: the floor of profile timing on this machine. Sleeps to absolute deadlines
 * (clock_nanosleep, TIMER_ABSTIME on CLOCK_MONOTONIC) at RATE_HZ for SECONDS and prints the
 * p50 and p99 of how late each wake-up was, in microseconds.
 * Usage: timer_floor RATE_HZ SECONDS */
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static int compare(const void* a, const void* b) {
  double x = *(const double*)a, y = *(const double*)b;
  return (x > y) - (x < y);
}

int main(int argc, char** argv) {
  if (argc != 3) return 2;
  const double rate = atof(argv[1]);
  const long n = (long)(rate * atof(argv[2]));
  if (rate <= 0 || n <= 0) return 2;
  double* late = malloc(sizeof(double) * (size_t)n);
  struct timespec start, now;
  clock_gettime(CLOCK_MONOTONIC, &start);
  const double t0 = start.tv_sec + start.tv_nsec * 1e-9;
  for (long k = 0; k < n; ++k) {
    const double due = t0 + (double)(k + 1) / rate;
    struct timespec at = {(time_t)due, (long)((due - (double)(time_t)due) * 1e9)};
    clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &at, NULL);
    clock_gettime(CLOCK_MONOTONIC, &now);
    late[k] = (now.tv_sec + now.tv_nsec * 1e-9 - due) * 1e6;
  }
  qsort(late, (size_t)n, sizeof(double), compare);
  printf("%.1f %.1f\n", late[n / 2], late[(long)(0.99 * (double)n)]);
  free(late);
  return 0;
}
