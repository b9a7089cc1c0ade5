#!/usr/bin/env bash
# Make the interface packages in interfaces/ visible to a plain `colcon build` and to
# `rosdep install --from-paths src`: both crawl the workspace's src/ and stop at the first
# package.xml on each path (this checkout's root is the dadt_ros package), so nothing under
# interfaces/ is found. Relative symlinks beside the checkout put them where both look (colcon
# and catkin_pkg follow symlinks).
#
#   scripts/link_interfaces.sh [SRC]     SRC: the workspace's src/ (default: the checkout's parent)
#
# dadt_interfaces is always linked. vision_msgs and tf2_msgs here are subsets of the ROS packages:
# where an underlay on AMENT_PREFIX_PATH (a sourced /opt/ros/jazzy, this venv) already has the
# package, its link is removed (or never made), so the real package is used and not shadowed.
# Rerun after sourcing another underlay; it is idempotent and touches only its own links.
set -euo pipefail
named=$(cd "$(dirname "$0")/.." && pwd)   # the checkout as the caller reached it
checkout=$(cd "$named" && pwd -P)
# The default is the directory the checkout sits in as the caller named it (the checkout itself
# may be a symlink into src/).
src=$(cd "${1:-$(dirname "$0")/../..}" && pwd -P)
install_dir="$(dirname "$src")/install"   # this workspace's own install, never an underlay

say() { printf '[link_interfaces] %s\n' "$*"; }

installed_in_underlay() {
  local prefix
  IFS=: read -r -a prefixes <<< "${AMENT_PREFIX_PATH:-}"
  for prefix in "${prefixes[@]}"; do
    [ -n "$prefix" ] || continue
    prefix=$(realpath -m "$prefix")
    case "$prefix/" in "$install_dir"/*) continue ;; esac
    if [ -e "$prefix/share/ament_index/resource_index/packages/$1" ] \
        || [ -e "$prefix/share/$1/package.xml" ]; then
      printf '%s\n' "$prefix"
      return 0
    fi
  done
  return 1
}

is_our_link() {
  [ -L "$1" ] && [ "$(realpath -m "$1")" = "$checkout/interfaces/$(basename "$1")" ]
}

for manifest in "$checkout"/interfaces/*/package.xml; do
  pkg=$(basename "$(dirname "$manifest")")
  link="$src/$pkg"
  underlay=""
  if [ "$pkg" != dadt_interfaces ]; then
    underlay=$(installed_in_underlay "$pkg" || true)
  fi
  if [ -n "$underlay" ]; then
    if is_our_link "$link"; then
      rm "$link"
      say "$pkg: installed in $underlay; removed the link to the bundled subset"
    else
      say "$pkg: installed in $underlay; the bundled subset is not linked"
    fi
    continue
  fi
  if is_our_link "$link"; then
    continue
  fi
  if [ -e "$link" ] || [ -L "$link" ]; then
    say "$pkg: $link exists and is not this checkout's; left as it is"
    continue
  fi
  if [ "$(cd "$(dirname "$named")" && pwd -P)" = "$src" ]; then
    target="$(basename "$named")/interfaces/$pkg"   # through the checkout's entry in src/
  else
    target=$(realpath -m --relative-to="$src" "$checkout/interfaces/$pkg")
  fi
  ln -s "$target" "$link"
  say "$pkg: linked $link"
done
