/*
 * A benchmark client of the pose_interp node's GetPose service, written on rcl in C.
 *
 * usage: get_pose_client SERVICE SOURCE T_START_NS T_END_NS STAMPS WARMUP CALLS [SEED]
 *
 * A Python client spends most of a 1000-stamp round trip turning the response into rclpy
 * messages; this client takes the response into the C structs that rosidl generates, so its
 * round trip is the node plus the transport. It waits up to SERVICE_WAIT_S for SERVICE, makes
 * WARMUP untimed and then CALLS timed calls one at a time, each with STAMPS random stamps in
 * [T_START_NS, T_END_NS) (sorted, new ones every call, drawn with splitmix64 from SEED), and
 * prints one line on stdout:
 *
 *   calls=<n> stamps=<k> p50_ms=<x> p90_ms=<x> p99_ms=<x> max_ms=<x> ok_statuses=<count>
 *
 * ok_statuses counts the OK statuses over the timed calls only. On stderr it prints the domain
 * id and discovery range that rcl_init took from ROS_DOMAIN_ID / ROS_AUTOMATIC_DISCOVERY_RANGE.
 *
 * Exit codes: 0 done; 1 an rcl call failed (or rcl used another domain id than ROS_DOMAIN_ID);
 * 2 usage; 3 timeout (service not available in SERVICE_WAIT_S, or a call not answered in
 * CALL_TIMEOUT_S); 4 a response differed from what was asked (success, sizes, sequence number).
 */

#include <errno.h>
#include <inttypes.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include <builtin_interfaces/msg/time.h>
#include <pose_interp_interfaces/srv/get_pose.h>
#include <rcl/graph.h>
#include <rcl/rcl.h>
#include <rosidl_runtime_c/string_functions.h>

#define PROG "get_pose_client"
#define NODE_NAME "bench_c_client"
#define NS_PER_S INT64_C(1000000000)
#define SERVICE_WAIT_S 30
#define SERVICE_POLL_NS INT64_C(10000000)
#define CALL_TIMEOUT_S 10
#define DEFAULT_SEED UINT64_C(1)

enum exit_code
{
  EXIT_OK = 0,
  EXIT_RCL = 1,
  EXIT_USAGE = 2,
  EXIT_TIMEOUT = 3,
  EXIT_MISMATCH = 4,
};

#include "bench_rcl.h"

static const char USAGE[] =
  "usage: " PROG " SERVICE SOURCE T_START_NS T_END_NS STAMPS WARMUP CALLS [SEED]\n";

typedef struct options
{
  const char * service;
  const char * source;
  int64_t t_start_ns;
  int64_t t_end_ns;
  size_t stamps;
  size_t warmup;
  size_t calls;
  uint64_t seed;
} options_t;

/* ---- arguments ---- */

static bool parse_int64(const char * text, int64_t * out)
{
  char * end = NULL;
  errno = 0;
  long long value = strtoll(text, &end, 10);
  if (errno != 0 || end == text || *end != '\0') {
    return false;
  }
  *out = (int64_t)value;
  return true;
}

static bool parse_count(const char * text, size_t * out)
{
  int64_t value = 0;
  if (!parse_int64(text, &value) || value < 0) {
    return false;
  }
  *out = (size_t)value;
  return true;
}

/* Prints one line naming the bad argument; returns false on any error. */
static bool parse_args(int argc, char ** argv, options_t * opt)
{
  if (argc != 8 && argc != 9) {
    fputs(USAGE, stderr);
    return false;
  }
  opt->service = argv[1];
  opt->source = argv[2];
  opt->seed = DEFAULT_SEED;
  const char * bad = NULL;
  if (!parse_int64(argv[3], &opt->t_start_ns)) {
    bad = "T_START_NS must be an integer (ns)";
  } else if (!parse_int64(argv[4], &opt->t_end_ns)) {
    bad = "T_END_NS must be an integer (ns)";
  } else if (opt->t_end_ns <= opt->t_start_ns) {
    bad = "T_END_NS must be greater than T_START_NS";
  } else if (opt->t_start_ns < 0 || opt->t_end_ns / NS_PER_S > INT32_MAX) {
    /* builtin_interfaces/Time holds int32 seconds; the node's stamps are epoch times */
    bad = "T_START_NS and T_END_NS must lie in [0, 2^31 s)";
  } else if (!parse_count(argv[5], &opt->stamps) || opt->stamps == 0) {
    bad = "STAMPS must be an integer >= 1";
  } else if (!parse_count(argv[6], &opt->warmup)) {
    bad = "WARMUP must be an integer >= 0";
  } else if (!parse_count(argv[7], &opt->calls) || opt->calls == 0) {
    bad = "CALLS must be an integer >= 1";
  } else if (argc == 9 && !parse_uint64(argv[8], &opt->seed)) {
    bad = "SEED must be an unsigned integer";
  }
  if (bad != NULL) {
    fprintf(stderr, PROG ": %s; %s", bad, USAGE);
    return false;
  }
  return true;
}

/* ---- stamps ---- */

/* splitmix64 (Steele, Lea, Flood 2014): one 64-bit state, one output per step. */
static uint64_t splitmix64_next(uint64_t * state)
{
  uint64_t z = (*state += UINT64_C(0x9E3779B97F4A7C15));
  z = (z ^ (z >> 30)) * UINT64_C(0xBF58476D1CE4E5B9);
  z = (z ^ (z >> 27)) * UINT64_C(0x94D049BB133111EB);
  return z ^ (z >> 31);
}

/* Uniform in [0, range) without modulo bias: reject the draws below 2^64 mod range. */
static uint64_t uniform_below(uint64_t * state, uint64_t range)
{
  uint64_t threshold = (0 - range) % range;
  for (;;) {
    uint64_t r = splitmix64_next(state);
    if (r >= threshold) {
      return r % range;
    }
  }
}

static int compare_int64(const void * a, const void * b)
{
  int64_t x = *(const int64_t *)a;
  int64_t y = *(const int64_t *)b;
  return (x > y) - (x < y);
}

/* New sorted stamps into the request's sequence (already sized to opt->stamps). */
static void fill_stamps(
  builtin_interfaces__msg__Time__Sequence * seq, int64_t * scratch_ns,
  const options_t * opt, uint64_t * rng)
{
  uint64_t range = (uint64_t)(opt->t_end_ns - opt->t_start_ns);
  for (size_t i = 0; i < opt->stamps; ++i) {
    scratch_ns[i] = opt->t_start_ns + (int64_t)uniform_below(rng, range);
  }
  qsort(scratch_ns, opt->stamps, sizeof(scratch_ns[0]), compare_int64);
  for (size_t i = 0; i < opt->stamps; ++i) {
    /* non-negative by the argument checks, so plain division is floor division */
    seq->data[i].sec = (int32_t)(scratch_ns[i] / NS_PER_S);
    seq->data[i].nanosec = (uint32_t)(scratch_ns[i] % NS_PER_S);
  }
}

/* ---- timing ---- */

static int64_t monotonic_ns(void)
{
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (int64_t)ts.tv_sec * NS_PER_S + ts.tv_nsec;
}

static int compare_double(const void * a, const void * b)
{
  double x = *(const double *)a;
  double y = *(const double *)b;
  return (x > y) - (x < y);
}

/*
 * Nearest-rank percentile of sorted samples: the smallest sample with at least p percent of
 * the samples at or below it, i.e. sorted[ceil(p / 100 * n) - 1] (no interpolation, so every
 * figure printed is one measured call; numpy's default interpolates and can differ slightly).
 */
static double percentile_nearest_rank(const double * sorted, size_t n, unsigned p)
{
  /* ceil(p * n / 100) in integers, to keep e.g. p99 of 100 samples at rank 99 exactly */
  size_t rank = ((size_t)p * n + 99) / 100;
  if (rank == 0) {
    rank = 1;
  }
  return sorted[rank - 1];
}

/* ---- rcl ---- */

static int wait_for_service(rcl_node_t * node, rcl_client_t * client, const char * service)
{
  int64_t deadline = monotonic_ns() + SERVICE_WAIT_S * NS_PER_S;
  for (;;) {
    bool available = false;
    if (rcl_service_server_is_available(node, client, &available) != RCL_RET_OK) {
      return rcl_failed("rcl_service_server_is_available");
    }
    if (available) {
      return EXIT_OK;
    }
    if (monotonic_ns() > deadline) {
      fprintf(stderr, PROG ": service %s not available within %d s\n", service,
        SERVICE_WAIT_S);
      return EXIT_TIMEOUT;
    }
    struct timespec pause = {0, SERVICE_POLL_NS};
    nanosleep(&pause, NULL);
  }
}

/*
 * One call: send, then wait on a wait set holding only this client until the response with
 * our sequence number has been taken. Stores the round trip in *elapsed_ns.
 */
static int call_once(
  rcl_client_t * client, rcl_wait_set_t * wait_set,
  const pose_interp_interfaces__srv__GetPose_Request * request,
  pose_interp_interfaces__srv__GetPose_Response * response, int64_t * elapsed_ns)
{
  int64_t sequence_number = 0;
  int64_t start = monotonic_ns();
  if (rcl_send_request(client, request, &sequence_number) != RCL_RET_OK) {
    return rcl_failed("rcl_send_request");
  }
  int64_t deadline = start + CALL_TIMEOUT_S * NS_PER_S;
  for (;;) {
    int64_t left = deadline - monotonic_ns();
    if (left <= 0) {
      fprintf(stderr, PROG ": request %" PRId64 " not answered within %d s\n",
        sequence_number, CALL_TIMEOUT_S);
      return EXIT_TIMEOUT;
    }
    if (rcl_wait_set_clear(wait_set) != RCL_RET_OK) {
      return rcl_failed("rcl_wait_set_clear");
    }
    if (rcl_wait_set_add_client(wait_set, client, NULL) != RCL_RET_OK) {
      return rcl_failed("rcl_wait_set_add_client");
    }
    rcl_ret_t ret = rcl_wait(wait_set, left);
    if (ret == RCL_RET_TIMEOUT) {
      continue;
    }
    if (ret != RCL_RET_OK) {
      return rcl_failed("rcl_wait");
    }
    if (wait_set->clients[0] == NULL) {
      continue;
    }
    rmw_service_info_t info;
    memset(&info, 0, sizeof(info));
    ret = rcl_take_response_with_info(client, &info, response);
    if (ret == RCL_RET_CLIENT_TAKE_FAILED) {
      continue;
    }
    if (ret != RCL_RET_OK) {
      return rcl_failed("rcl_take_response_with_info");
    }
    *elapsed_ns = monotonic_ns() - start;
    /* one call at a time and every earlier one answered: any other number is a stray answer */
    if (info.request_id.sequence_number != sequence_number) {
      fprintf(stderr, PROG ": response to request %" PRId64 ", expected %" PRId64 "\n",
        info.request_id.sequence_number, sequence_number);
      return EXIT_MISMATCH;
    }
    return EXIT_OK;
  }
}

/* Checks one response against what was asked; adds its OK statuses to *ok. */
static int check_response(
  const pose_interp_interfaces__srv__GetPose_Response * response, size_t stamps,
  uint64_t * ok)
{
  if (!response->success) {
    fprintf(stderr, PROG ": success is false, expected true (message: '%s')\n",
      response->message.data ? response->message.data : "");
    return EXIT_MISMATCH;
  }
  if (response->poses.size != stamps) {
    fprintf(stderr, PROG ": poses.size %zu, expected %zu\n", response->poses.size, stamps);
    return EXIT_MISMATCH;
  }
  if (response->status.size != stamps) {
    fprintf(stderr, PROG ": status.size %zu, expected %zu\n", response->status.size, stamps);
    return EXIT_MISMATCH;
  }
  for (size_t i = 0; i < stamps; ++i) {
    if (response->status.data[i] == pose_interp_interfaces__srv__GetPose_Response__OK) {
      ++*ok;
    }
  }
  return EXIT_OK;
}

/* Warm-up and timed calls; fills elapsed_ms (opt->calls entries) and *ok. */
static int run_calls(
  rcl_client_t * client, rcl_wait_set_t * wait_set, const options_t * opt,
  double * elapsed_ms, uint64_t * ok)
{
  int rc = EXIT_RCL;
  uint64_t rng = opt->seed;
  int64_t * scratch_ns = malloc(opt->stamps * sizeof(int64_t));
  pose_interp_interfaces__srv__GetPose_Request request;
  pose_interp_interfaces__srv__GetPose_Response response;
  bool request_ok = pose_interp_interfaces__srv__GetPose_Request__init(&request);
  bool response_ok = pose_interp_interfaces__srv__GetPose_Response__init(&response);
  if (scratch_ns == NULL || !request_ok || !response_ok ||
    !rosidl_runtime_c__String__assign(&request.source, opt->source) ||
    !builtin_interfaces__msg__Time__Sequence__init(&request.stamps, opt->stamps))
  {
    fprintf(stderr, PROG ": out of memory for a request of %zu stamps\n", opt->stamps);
    goto done;
  }
  /* method stays "" (the source's configured method), from __init; __init leaves the bools as
   * they were on the stack (rosidl's C __init sets primitives only when the .srv gives a
   * default), so they are set here: a stray with_covariance asked the node for covariances */
  request.with_twist = false;
  request.with_covariance = false;
  for (size_t i = 0; i < opt->warmup + opt->calls; ++i) {
    bool timed = i >= opt->warmup;
    fill_stamps(&request.stamps, scratch_ns, opt, &rng);
    int64_t elapsed_ns = 0;
    rc = call_once(client, wait_set, &request, &response, &elapsed_ns);
    if (rc != EXIT_OK) {
      goto done;
    }
    uint64_t ok_here = 0;
    rc = check_response(&response, opt->stamps, &ok_here);
    if (rc != EXIT_OK) {
      goto done;
    }
    if (timed) {
      elapsed_ms[i - opt->warmup] = (double)elapsed_ns / 1e6;
      *ok += ok_here;
    }
  }
  rc = EXIT_OK;
done:
  if (response_ok) {
    pose_interp_interfaces__srv__GetPose_Response__fini(&response);
  }
  if (request_ok) {
    pose_interp_interfaces__srv__GetPose_Request__fini(&request);
  }
  free(scratch_ns);
  return rc;
}

static void print_summary(const options_t * opt, double * elapsed_ms, uint64_t ok)
{
  qsort(elapsed_ms, opt->calls, sizeof(elapsed_ms[0]), compare_double);
  printf("calls=%zu stamps=%zu p50_ms=%.3f p90_ms=%.3f p99_ms=%.3f max_ms=%.3f "
    "ok_statuses=%" PRIu64 "\n", opt->calls, opt->stamps,
    percentile_nearest_rank(elapsed_ms, opt->calls, 50),
    percentile_nearest_rank(elapsed_ms, opt->calls, 90),
    percentile_nearest_rank(elapsed_ms, opt->calls, 99),
    elapsed_ms[opt->calls - 1], ok);
  fflush(stdout);
}

int main(int argc, char ** argv)
{
  options_t opt;
  if (!parse_args(argc, argv, &opt)) {
    return EXIT_USAGE;
  }
  double * elapsed_ms = calloc(opt.calls, sizeof(double));
  if (elapsed_ms == NULL) {
    fprintf(stderr, PROG ": out of memory for %zu calls\n", opt.calls);
    return EXIT_RCL;
  }

  bench_rcl_t b;
  rcl_client_t client = rcl_get_zero_initialized_client();
  rcl_wait_set_t wait_set = rcl_get_zero_initialized_wait_set();
  bool have_client = false, have_wait_set = false;
  int rc = bench_rcl_start(&b, NODE_NAME);
  if (rc != EXIT_OK) {
    goto cleanup;
  }
  rc = EXIT_RCL;

  rcl_client_options_t client_options = rcl_client_get_default_options();
  const rosidl_service_type_support_t * type_support =
    ROSIDL_GET_SRV_TYPE_SUPPORT(pose_interp_interfaces, srv, GetPose);
  if (rcl_client_init(&client, &b.node, type_support, opt.service, &client_options) !=
    RCL_RET_OK)
  {
    rc = rcl_failed("rcl_client_init");
    goto cleanup;
  }
  have_client = true;

  if (rcl_wait_set_init(&wait_set, 0, 0, 0, 1, 0, 0, &b.context, b.allocator) !=
    RCL_RET_OK)
  {
    rc = rcl_failed("rcl_wait_set_init");
    goto cleanup;
  }
  have_wait_set = true;

  rc = wait_for_service(&b.node, &client, opt.service);
  if (rc != EXIT_OK) {
    goto cleanup;
  }
  uint64_t ok = 0;
  rc = run_calls(&client, &wait_set, &opt, elapsed_ms, &ok);
  if (rc == EXIT_OK) {
    print_summary(&opt, elapsed_ms, ok);
  }

cleanup:
  /* a failure while finishing only matters when the run itself went well */
  if (have_wait_set && rcl_wait_set_fini(&wait_set) != RCL_RET_OK && rc == EXIT_OK) {
    rc = rcl_failed("rcl_wait_set_fini");
  }
  if (have_client && rcl_client_fini(&client, &b.node) != RCL_RET_OK && rc == EXIT_OK) {
    rc = rcl_failed("rcl_client_fini");
  }
  rc = bench_rcl_finish(&b, rc);
  free(elapsed_ms);
  return rc;
}
