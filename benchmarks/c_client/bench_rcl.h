/*
 * What get_pose_client.c and trivial_server.c share: rcl start-up (context and node from the
 * environment's ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE), its report on stderr, its
 * orderly finish, and the one-line rcl error.
 *
 * Include after defining PROG (the program's name for messages) and the exit codes EXIT_OK and
 * EXIT_RCL; every function is static, so each program gets its own copy.
 */

#ifndef POSE_INTERP_BENCH_RCL_H_
#define POSE_INTERP_BENCH_RCL_H_

#include <errno.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

#include <rcl/discovery_options.h>
#include <rcl/error_handling.h>
#include <rcl/rcl.h>
#include <rmw/types.h>

/* rcl's last error as one line on stderr; returns EXIT_RCL. */
static int rcl_failed(const char * what)
{
  fprintf(stderr, PROG ": %s failed: %s\n", what, rcl_get_error_string().str);
  rcl_reset_error();
  return EXIT_RCL;
}

/* A whole unsigned decimal number; a sign (which strtoull would wrap around) is refused. */
static bool parse_uint64(const char * text, uint64_t * out)
{
  char * end = NULL;
  errno = 0;
  if (text[0] == '-' || text[0] == '+') {
    return false;
  }
  unsigned long long value = strtoull(text, &end, 10);
  if (errno != 0 || end == text || *end != '\0') {
    return false;
  }
  *out = (uint64_t)value;
  return true;
}

/*
 * Prints what rcl_init took from the environment; fails when the domain id is not the one
 * ROS_DOMAIN_ID names (the peer would never be found there).
 */
static int report_domain(rcl_context_t * context)
{
  size_t domain_id = 0;
  if (rcl_context_get_domain_id(context, &domain_id) != RCL_RET_OK) {
    return rcl_failed("rcl_context_get_domain_id");
  }
  const rmw_context_t * rmw_context = rcl_context_get_rmw_context(context);
  const char * range = "?";
  const char * rmw = "?";
  if (rmw_context != NULL) {
    rmw = rmw_context->implementation_identifier;
    const char * name = rcl_automatic_discovery_range_to_string(
      rmw_context->options.discovery_options.automatic_discovery_range);
    if (name != NULL) {
      range = name;
    }
  }
  const char * env_domain = getenv("ROS_DOMAIN_ID");
  const char * env_range = getenv("ROS_AUTOMATIC_DISCOVERY_RANGE");
  fprintf(stderr, PROG ": rcl domain id %zu (ROS_DOMAIN_ID=%s), discovery range %s "
    "(ROS_AUTOMATIC_DISCOVERY_RANGE=%s), rmw %s\n", domain_id,
    env_domain ? env_domain : "<unset>", range, env_range ? env_range : "<unset>",
    rmw);
  uint64_t wanted = 0;
  if (env_domain != NULL && env_domain[0] != '\0' &&
    (!parse_uint64(env_domain, &wanted) || wanted != (uint64_t)domain_id))
  {
    fprintf(stderr, PROG ": rcl uses domain id %zu, not ROS_DOMAIN_ID=%s\n", domain_id,
      env_domain);
    return EXIT_RCL;
  }
  return EXIT_OK;
}

/* The rcl objects every program needs, and which of them exist. */
typedef struct bench_rcl
{
  rcl_allocator_t allocator;
  rcl_init_options_t init_options;
  rcl_context_t context;
  rcl_node_t node;
  bool have_options;
  bool have_context;
  bool have_node;
} bench_rcl_t;

/*
 * Init options, context (no argv: the programs' arguments are not ROS arguments; domain id and
 * discovery range are left at their defaults, so rcl_init reads them from the environment) and
 * a node without /rosout (logging is not configured). On failure, what was made is recorded for
 * bench_rcl_finish.
 */
static int bench_rcl_start(bench_rcl_t * b, const char * node_name)
{
  b->allocator = rcl_get_default_allocator();
  b->init_options = rcl_get_zero_initialized_init_options();
  b->context = rcl_get_zero_initialized_context();
  b->node = rcl_get_zero_initialized_node();
  b->have_options = b->have_context = b->have_node = false;
  if (rcl_init_options_init(&b->init_options, b->allocator) != RCL_RET_OK) {
    return rcl_failed("rcl_init_options_init");
  }
  b->have_options = true;
  if (rcl_init(0, NULL, &b->init_options, &b->context) != RCL_RET_OK) {
    return rcl_failed("rcl_init");
  }
  b->have_context = true;
  int rc = report_domain(&b->context);
  if (rc != EXIT_OK) {
    return rc;
  }
  rcl_node_options_t node_options = rcl_node_get_default_options();
  node_options.enable_rosout = false;
  if (rcl_node_init(&b->node, node_name, "", &b->context, &node_options) != RCL_RET_OK) {
    return rcl_failed("rcl_node_init");
  }
  b->have_node = true;
  if (rcl_node_options_fini(&node_options) != RCL_RET_OK) {  /* rcl_node_init keeps a copy */
    return rcl_failed("rcl_node_options_fini");
  }
  return EXIT_OK;
}

/*
 * Finishes what bench_rcl_start made, in reverse order; returns rc, or the first failure while
 * finishing when rc was EXIT_OK (a failure then only matters when the run itself went well).
 */
static int bench_rcl_finish(bench_rcl_t * b, int rc)
{
  if (b->have_node && rcl_node_fini(&b->node) != RCL_RET_OK && rc == EXIT_OK) {
    rc = rcl_failed("rcl_node_fini");
  }
  if (b->have_context) {
    if (rcl_shutdown(&b->context) != RCL_RET_OK && rc == EXIT_OK) {
      rc = rcl_failed("rcl_shutdown");
    }
    if (rcl_context_fini(&b->context) != RCL_RET_OK && rc == EXIT_OK) {
      rc = rcl_failed("rcl_context_fini");
    }
  }
  if (b->have_options && rcl_init_options_fini(&b->init_options) != RCL_RET_OK &&
    rc == EXIT_OK)
  {
    rc = rcl_failed("rcl_init_options_fini");
  }
  return rc;
}

#endif  /* POSE_INTERP_BENCH_RCL_H_ */
