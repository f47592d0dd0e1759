"""The nuPlan formats: log DB schema and reader, GeoPackage maps, locations."""
